"""The reference rule (``reference.py``) as a run of the shared loop (``training/loop.py``).

``cernet train --rule release`` lands here (through ``bptt_adam.train``, ``ReleaseRun``).  The run folder is
the BPTT one (seed_NN.safetensors + seed_NN.json, run.json), so ``cernet evaluate``, ``generate``
and ``infer`` read it unchanged.  Each seed's JSON holds both loss normalisations, computed in
the training pass (with that epoch's feedback), minimum over epochs:

  min_loss / loss_history                    ours: Eq. 7 averaged over (t, letter),
                                             0.5 (||eps||^2 + sum_n alpha_n ||e_h[n]||^2) with
                                             this epoch's posterior rates
  min_loss_released / loss_history_released  the released code's: mean over (t, letter) of the
                                             sum over axes of eps^2 (twice ours' eps term)

The weights kept are the last epoch's (``keep='last'``, the release; ``best_epoch`` is then only
where the minimum was) or those of the epoch with the lowest released loss (``keep='best'``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cernet_cli.training.config import TrainConfig
from cernet_cli.training.loop import BestSoFar, RunData, TrainResult, gradient_kernel, saved_config, write_checkpoints
from cernet_cli.training.release import ReferenceRule, init_network
from cernet_cli.training.resume import copy_into

LOSS_OURS = "Eq. 7 averaged over time steps and letters, 0.5 (||eps||^2 + sum_n alpha_n ||e_n||^2), this epoch's rates"
LOSS_RELEASED = "mean over (t, letter) of the sum over axes of (x - x_obs)^2 (the released code's)"


@dataclass
class ReferenceResult(TrainResult):
    """A reference-rule run: ``min_loss``/``history`` in our normalisation, ``*_released`` in the release's."""

    min_loss_released: list[float] = None
    last_loss: list[float] = None
    last_loss_released: list[float] = None
    history_released: np.ndarray = None
    reference: dict = None

    def summary(self) -> dict:
        s = super().summary()
        s.update(
            rule="reference", lr=None, reference=self.reference, loss={"min_loss": LOSS_OURS, "min_loss_released": LOSS_RELEASED}
        )
        for row, mr, ll, llr in zip(s["seeds"], self.min_loss_released, self.last_loss, self.last_loss_released):
            row.update(min_loss_released=mr, last_loss=ll, last_loss_released=llr)
        return s


class _Record:
    """Per seed: both losses per epoch, their minima, and (keep='best') the weights of the best epoch."""

    def __init__(self, params, epochs: int):
        self.best = BestSoFar(params, epochs)  # over the released loss: the run's reported minimum
        self.ours = np.zeros((epochs, params[0].shape[0]), dtype=np.float32)
        self.min_ours = np.full(params[0].shape[0], np.inf)
        self.done = 0

    def update(self, epoch: int, ours: np.ndarray, released: np.ndarray) -> None:
        self.best.update(epoch, released)
        self.ours[epoch] = ours
        self.min_ours = np.minimum(self.min_ours, ours)
        self.done = epoch + 1

    def seed_info(self, i: int) -> dict:
        d, h, r = self.done, self.ours[: self.done, i], self.best.history[: self.done, i]
        return {
            "best_epoch": int(self.best.epoch[i]),
            "min_loss": float(self.min_ours[i]),
            "min_loss_released": float(self.best.loss[i]),
            "epochs_done": d,
            "last_loss": float(h[-1]) if d else None,
            "last_loss_released": float(r[-1]) if d else None,
            "loss_history": [round(float(v), 8) for v in h],
            "loss_history_released": [round(float(v), 8) for v in r],
        }


def _info(rule: ReferenceRule, epochs: int, device: str) -> dict:
    rc = rule.rc
    return {
        "rule": "reference",
        "epochs": epochs,
        "reference": rc.to_dict(),
        "lrs": rule.lrs,
        "alpha_x0": rule.alpha_x0,
        "alpha_x_zero_at_epoch": rule.decay_end_epoch,
        "betas": list(rule.adam.betas),
        "adam_eps": rule.adam.eps,
        "grad_clip": rc.clip,
        "loss": {"min_loss": LOSS_OURS, "min_loss_released": LOSS_RELEASED},
        "kept": rc.keep,
        "device": device,
    }


class ReleaseRun:
    """The released regime on one run (a ``training.loop.Rule``): the rule, the record of both
    losses, and its resume state (weights, the hand-written Adam's moments and step, the record)."""

    def __init__(self, config: TrainConfig, data: RunData, out: Path | None):
        rc, cfg = config.rule, data.cfg
        self.cfg, self.epochs, self.out, self.seed_list, self.rc = cfg, config.epochs, out, data.seed_list, rc
        self.net = init_network(cfg, self.seed_list, rc).to(device=config.device, dtype=data.dtype)
        self.rule = ReferenceRule(self.net, data.C, data.x, self.epochs, rc)
        self.rule.kernel = gradient_kernel(config)  # numba | torch: what computes the pass
        self.rec = _Record(list(self.net.parameters()), self.epochs)
        self.names = list(self.rule.params)
        self.info = {**data.info(), "training": _info(self.rule, self.epochs, config.device)}
        self.settings = data.settings("reference", saved_config(config, data.identity), self.info)

    def epoch(self, epoch: int):
        p = self.rule.forward(epoch)  # losses of the current weights, and their deltas
        ours = p.loss.cpu().numpy()
        self.rec.update(epoch, ours, p.loss_released.cpu().numpy())
        self.rule.update(p)
        return ours, self.rec.min_ours

    def write(self, done: int, final: bool = False) -> None:
        weights = self.rec.best.weights if self.rc.keep == "best" else list(self.net.parameters())
        write_checkpoints(self.out, self.cfg, self.seed_list, weights, self.info, self.rec.seed_info)

    def state(self, done: int):
        r, a = self.rule, self.rule.adam
        tensors = {
            **{f"param.{n}": p for n, p in r.params.items()},
            **{f"adam.m.{n}": a.m[n] for n in self.names},
            **{f"adam.v.{n}": a.v[n] for n in self.names},
            **self.rec.best.state(self.names, done, history="history_released"),
            "history": torch.as_tensor(self.rec.ours[:done]),
            "min_ours": torch.as_tensor(self.rec.min_ours),
        }
        return tensors, {"adam_t": a.t}

    def restore(self, t, meta: dict, done: int) -> None:
        r, a, rec = self.rule, self.rule.adam, self.rec
        copy_into(r.params, t, "param.", self.names)
        copy_into(a.m, t, "adam.m.", self.names)
        copy_into(a.v, t, "adam.v.", self.names)
        rec.best.restore(t, self.names, done, history="history_released")
        a.t = int(meta["adam_t"])
        rec.ours[:done] = t["history"].numpy()
        rec.min_ours[:] = t["min_ours"].numpy()
        rec.done = done

    def result(self, done: int, wall: float, interrupted: bool, resumed_from: int | None) -> ReferenceResult:
        rec = self.rec
        info_i = [rec.seed_info(i) for i in range(len(self.seed_list))]
        return ReferenceResult(
            self.out,
            self.cfg,
            self.seed_list,
            [r["min_loss"] for r in info_i],
            [r["best_epoch"] for r in info_i],
            rec.done,
            wall,
            interrupted,
            rec.ours[: rec.done],
            lr=None,
            truncate=None,
            resumed_from=resumed_from,
            min_loss_released=[r["min_loss_released"] for r in info_i],
            last_loss=[r["last_loss"] for r in info_i],
            last_loss_released=[r["last_loss_released"] for r in info_i],
            history_released=rec.best.history[: rec.done],
            reference=self.rc.to_dict(),
        )

    def diverged(self, epoch: int) -> Exception:
        raise AssertionError("the released rule never reports divergence")
