"""Going back after a blow-up (bptt ``recover``): a seed's best weights and Adam moments, at half its step.

A full-batch run at lr 1.5e-2 often blows up and stays up: the default PbDlib 3-shot run (seed 0)
at epoch 1,473 of 2,000, loss 1.2e-4 -> over 1e-3 for the rest of the run; a 4,000-epoch run
(seed 1) at epoch 1,841, loss 1e-4 -> 31, never under 1e-2 again.  Best-so-far keeps the weights
from before, but every epoch after is lost.  ``Recovery`` watches each seed's loss:

* a seed whose loss stays over ``BLOWUP`` x its best for ``PATIENCE`` epochs in a row (at once
  when it is not finite) goes back to the weights (and take codes) of its best epoch, with the
  Adam moments it had there (the moments after a blow-up hold its gradients);
* from then on each of its updates is ``scale`` x what Adam proposes (``scale`` halves at every
  going back: a step of half the size, as a rate halved for that seed alone, the other seeds of
  the ensemble going on as they were);
* at most ``MAX_BACKS`` times per seed; after that it is left as before this module (best-so-far
  still keeps its best, and a run whose every seed is not finite stops as diverged).

A one-epoch spike (the first epochs of a run, a mini-batch's bad step) is left alone: it comes
back down by itself within ``PATIENCE`` epochs.  Measured in bench/results/training_recipe.md
"Going back after a blow-up".
"""

from __future__ import annotations

import numpy as np
import torch

BLOWUP = 10.0  # a loss this many times the seed's best ...
PATIENCE = 25  # ... for this many epochs in a row sends the seed back
MAX_BACKS = 4  # at most this many times per seed (its step is then 1/16 of Adam's)


class Recovery:
    """Per seed of an ensemble of E: the Adam moments of its best epoch, its count of epochs over
    the blow-up line, and the epochs it went back at (``backs``; its step scale follows from them)."""

    def __init__(self, opt: torch.optim.Optimizer, params: list[torch.Tensor], codes=None):
        self.opt, self.params, self.codes = opt, params, codes
        E = params[0].shape[0]
        self.m = [torch.zeros_like(p) for p in params]
        self.v = [torch.zeros_like(p) for p in params]
        self.code_m = torch.zeros_like(codes.d) if codes is not None else None
        self.code_v = torch.zeros_like(codes.d) if codes is not None else None
        self.bad = np.zeros(E, dtype=int)
        self.backs: list[list[int]] = [[] for _ in range(E)]

    @property
    def scale(self) -> np.ndarray:
        """(E,) each seed's step factor: half for every time it went back."""
        return 0.5 ** np.array([len(b) for b in self.backs], dtype=float)

    def moments(self, copy: bool = True) -> tuple:
        """The Adam moments now: (weights' first, weights' second, take codes' first, second);
        None where Adam has not stepped yet.  ``copy``: clones (taken when an epoch starts whose
        loss is known only after its steps: ``keep(improved, at=...)``)."""
        grab = (lambda t: t.detach().clone()) if copy else (lambda t: t)  # noqa: E731
        states = [self.opt.state.get(p, {}) for p in self.params]
        m = [grab(st["exp_avg"]) if "exp_avg" in st else None for st in states]
        v = [grab(st["exp_avg_sq"]) if "exp_avg_sq" in st else None for st in states]
        codes = (grab(self.codes.m), grab(self.codes.v)) if self.codes is not None else (None, None)
        return m, v, *codes

    def keep(self, improved: np.ndarray, at: tuple | None = None) -> None:
        """The seeds ``improved`` (E,) bool have a new best: keep their Adam moments of now (those
        the best weights were about to be updated with), or ``at`` (``moments()`` taken when the
        epoch whose weights are kept started)."""
        if not improved.any():
            return
        m = torch.as_tensor(improved, device=self.params[0].device)
        first, second, code_m, code_v = at if at is not None else self.moments(copy=False)
        with torch.no_grad():
            for bm, bv, fm, fv in zip(self.m, self.v, first, second):
                bm[m] = fm[m] if fm is not None else 0.0
                bv[m] = fv[m] if fv is not None else 0.0
            if self.codes is not None:
                self.code_m[m], self.code_v[m] = code_m[m], code_v[m]

    def check(self, epoch: int, loss: np.ndarray, best) -> np.ndarray:
        """After ``best.update(epoch, loss)``: send back the seeds that blew up (module docstring);
        returns which (E,) bool.  ``best``: the run's ``training.loop.BestSoFar`` over the
        parameters and then the take codes' offsets."""
        finite = np.isfinite(loss)
        over = ~finite | (loss > BLOWUP * best.loss)
        self.bad = np.where(over, self.bad + 1, 0)
        can = np.array([len(b) < MAX_BACKS for b in self.backs]) & np.isfinite(best.loss)
        back = can & (~finite | (self.bad >= PATIENCE))
        if not back.any():
            return back
        m = torch.as_tensor(back, device=self.params[0].device)
        with torch.no_grad():
            for p, w, bm, bv in zip(self.params, best.weights, self.m, self.v):
                p[m] = w[m]
                st = self.opt.state.get(p, {})
                if "exp_avg" in st:
                    st["exp_avg"][m], st["exp_avg_sq"][m] = bm[m], bv[m]
                if p.grad is not None:  # this epoch's gradient is the blown-up weights'
                    p.grad[m] = 0.0
            if self.codes is not None:
                self.codes.d[m] = best.weights[len(self.params)][m]
                self.codes.m[m], self.codes.v[m] = self.code_m[m], self.code_v[m]
                if getattr(self.codes, "grad", None) is not None:
                    self.codes.grad[m] = 0.0
        for i in np.flatnonzero(back):
            self.backs[i].append(int(epoch))
        self.bad[back] = 0
        return back

    def before_step(self) -> list[torch.Tensor] | None:
        """The weights before an optimizer step, when some seed's step is scaled (else None)."""
        if (self.scale == 1.0).all():
            return None
        return [p.detach().clone() for p in self.params]

    def after_step(self, before: list[torch.Tensor] | None) -> None:
        """Scale each seed's update of the step just taken: w = before + scale * (w - before)."""
        if before is None:
            return
        scale = self.scale
        m = torch.as_tensor(scale != 1.0, device=self.params[0].device)  # the others keep Adam's step bit for bit
        with torch.no_grad():
            for p, b in zip(self.params, before):
                s = torch.as_tensor(scale, dtype=p.dtype, device=p.device)[m].view(-1, *([1] * (p.dim() - 1)))
                p[m] = b[m] + s * (p[m] - b[m])

    def code_lr(self, lr: float):
        """The take codes' rate: ``lr``, or (E, 1, 1) per-seed rates once some seed is scaled."""
        scale = self.scale
        if (scale == 1.0).all():
            return lr
        return torch.as_tensor(lr * scale, dtype=self.codes.d.dtype, device=self.codes.d.device).view(-1, 1, 1)

    def state(self, names: list[str]) -> dict[str, torch.Tensor]:
        """Its part of the resume state (training/resume.py)."""
        out = {f"recover.m.{n}": t for n, t in zip(names, self.m)}
        out.update({f"recover.v.{n}": t for n, t in zip(names, self.v)})
        if self.codes is not None:
            out.update({"recover.codes.m": self.code_m, "recover.codes.v": self.code_v})
        return {**out, "recover.bad": torch.as_tensor(self.bad)}

    def restore(self, tensors: dict[str, torch.Tensor], names: list[str], backs: list[list[int]]) -> None:
        with torch.no_grad():
            for n, bm, bv in zip(names, self.m, self.v):
                bm.copy_(tensors[f"recover.m.{n}"])
                bv.copy_(tensors[f"recover.v.{n}"])
            if self.codes is not None:
                self.code_m.copy_(tensors["recover.codes.m"])
                self.code_v.copy_(tensors["recover.codes.v"])
        self.bad[:] = tensors["recover.bad"].numpy()
        self.backs = [list(map(int, b)) for b in backs]
