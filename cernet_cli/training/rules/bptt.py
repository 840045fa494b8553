"""Training CERNet by back-propagation through time on the loss of Eq. 7 (paper Sec. 3).

Several seeds train side by side as one ensemble (every weight has a leading seed axis, every
matmul is a batched one), so 10 seeds cost far less than 10 runs.  Adam (0.9, 0.999, eps 1e-6),
global L2 gradient clipping at 1.0 *per seed*, and for each seed the checkpoint kept is the
epoch with the lowest loss.

Loss normalisation (what we report as "loss"): Eq. 7 averaged over time steps and sequences,
  L = mean_{b,t} 0.5 * ( ||eps_t||^2 + sum_n alpha_n ||e_t^n||^2 ),
in the scaled units ([-0.9, 0.9]) the network is trained in.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cernet_cli import constants as K
from cernet_cli.model.bptt import Want, loss_and_grads
from cernet_cli.model.checkpoint import TAKE_CODES
from cernet_cli.model.network import CERNet
from cernet_cli.training.config import TrainConfig
from cernet_cli.training.parts import (
    BestSoFar,
    RunData,
    TrainingDiverged,
    TrainResult,
    _only,
    check_settings,
    gradient_kernel,
    init_ensemble,
    saved_config,
    write_checkpoints,
)
from cernet_cli.training.resume import copy_into, restore_torch_adam, torch_adam_tensors


def clip_per_member(params, max_norm: float) -> torch.Tensor:
    """Global L2 clipping of each ensemble member's gradient separately; returns the norms (E,)."""
    sq = None
    for p in params:
        g = p.grad.flatten(1).pow(2).sum(1)
        sq = g if sq is None else sq + g
    norms = sq.sqrt()
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for p in params:
        p.grad.mul_(scale.view(-1, *([1] * (p.dim() - 1))))
    return norms


def prefix_weights(T: int, B: int, share: float = 1.0) -> torch.Tensor:
    """(T,) loss weights of ``prefix_loss``: w_t = (1/T) sum_{n=t+1..T} 1/n, divided by B: the mean
    over the prefix lengths n = 1..T of the mean loss of the first n steps (they sum to 1 / B).
    ``share`` < 1 (``prefix_share``): share x those + (1 - share) x Eq. 7's mean, 1 / (T B) each."""
    inv = 1.0 / torch.arange(1, T + 1, dtype=torch.float64)
    prefix = (inv.flip(0).cumsum(0).flip(0) / (T * B)).to(torch.float32)
    if share == 1.0:
        return prefix
    return (1 - share) * torch.full((T,), 1.0 / (T * B)) + share * prefix


def gradients(by: str, net: CERNet, C: torch.Tensor, x: torch.Tensor, truncate, want_C: bool, weight):
    """``bptt.loss_and_grads`` of Eq. 7 with feedback from a zero state, by the kernel ``by`` ("numba" | "torch")."""
    want = Want(want_params=True, want_C=want_C, feedback=True, truncate=truncate)
    if by == "numba":
        from cernet_cli.model.kernels import numba_loss_and_grads

        return numba_loss_and_grads(net, C, x, want, weight)
    return loss_and_grads(net, C, x, want=want, weight=weight)


def bptt_epoch(
    net: CERNet,
    C: torch.Tensor,
    x: torch.Tensor,
    named,
    by: str = "torch",
    truncate: int | None = None,
    codes=None,
    weight=None,
) -> torch.Tensor:
    """Gradients of Eq. 7 into every parameter's ``.grad``; returns the per-seed loss (E,).
    ``by``: what computes them, "numba" | "torch" (``gradients``) or "autograd" (the check).
    ``codes`` (training/take_codes.py): the per-take class vectors replace ``C``; dL/dC goes to ``codes.grad``.
    ``weight``: per-step loss weights (``prefix_weights``; None: the mean)."""
    if by == "autograd":  # torch autograd: the check of the hand-written gradients
        if codes is not None:
            raise ValueError("take_codes is implemented in the hand-written BPTT only (autograd=False)")
        _, terms, _ = net(C, x)
        per_seed = terms.mean(dim=(1, 2))  # (E,)
        for _, p in named:
            p.grad = None
        per_seed.sum().backward()
        return per_seed.detach()
    Cs = codes.C if codes is not None else C.expand(net.E, -1, -1)
    per_seed, grads, dC, _ = gradients(by, net, Cs, x, truncate, codes is not None, weight)
    if codes is not None:
        codes.grad = dC
    for name, p in named:
        p.grad = grads[name]
    return per_seed.detach()


class BPTTRule:
    """The BPTT + Adam rule on one run (a ``training.loop.Rule``): ensemble, optimizer, schedules, best-so-far."""

    def __init__(self, config: TrainConfig, data: RunData, out: Path | None):
        r, cfg, device = config.rule, data.cfg, config.device
        check_settings(cfg, r.lr)
        self.cfg, self.epochs, self.out, self.seed_list = cfg, config.epochs, out, data.seed_list
        self.lr, self.truncate, self.identity = r.lr, r.truncate, data.identity
        self.by = gradient_kernel(config)  # autograd | numba | torch
        self.batch = r.batch
        self.prefix_loss = bool(r.prefix_loss)
        self.prefix_share = float(r.prefix_share)  # resolve: 1 unless given or the recipe's
        torch.manual_seed(self.seed_list[0])
        self.net = init_ensemble(cfg, self.seed_list).to(device=device, dtype=data.dtype)
        self.x, self.C = data.x, data.C
        self.codes = None  # one class vector learnt per take (training/take_codes.py)
        if r.take_codes:
            from cernet_cli.training.take_codes import TakeCodes

            self.codes = TakeCodes(data.ds.class_index, len(data.ds.classes), self.net.E, data.dtype, device)
        self.named = list(self.net.named_parameters())
        self.names = [n for n, _ in self.named]
        self.params = [p for _, p in self.named]
        self.opt = torch.optim.Adam(self.params, lr=r.lr, betas=K.ADAM_BETAS, eps=K.ADAM_EPS)
        # best-so-far keeps the take codes with the weights that gave the lowest loss: they belong together
        extra = [self.codes.d] if self.codes is not None else []
        self.tracked, self.tracked_names = self.params + extra, self.names + ["codes.d"] * len(extra)
        self.best = BestSoFar(self.tracked, self.epochs)
        self.recovery = None  # going back after a blow-up (training/recovery.py)
        if r.recover:
            from cernet_cli.training.recovery import Recovery

            self.recovery = Recovery(self.opt, self.params, self.codes)
        self.info = {
            **data.info(),
            "training": {
                "lr": r.lr,
                "epochs": self.epochs,
                "betas": K.ADAM_BETAS,
                "adam_eps": K.ADAM_EPS,
                "grad_clip": K.GRAD_CLIP,
                "loss": "mean over steps and sequences of Eq. 7",
                "device": device,
                "truncate": r.truncate,
                "take_codes": bool(r.take_codes),
                "batch": r.batch,
                "prefix_loss": bool(r.prefix_loss),
                "prefix_share": self.prefix_share if r.prefix_loss else None,
                "recover": bool(r.recover),
            },
        }
        from cernet_cli.training.schedules import EpochSchedule

        self.sched = EpochSchedule(self.opt, self.net, self.epochs, r.lr, r.schedule, r.warmup, r.alpha_decay_at)
        self.info["training"].update(self.sched.to_dict())
        if self.codes is not None:  # the takes the checkpoint's take_codes tensor belongs to, in order
            self.info["take_code_labels"] = [str(l) for l in data.ds.labels]
        self.settings = {**data.settings("bptt", saved_config(config, data.identity), self.info), "autograd": r.autograd}

    def epoch(self, epoch: int):
        self.sched(epoch)
        if self.batch is not None and self.batch < self.x.shape[1]:
            return self.minibatch_epoch(epoch)
        w = self.weight(self.x.shape[1])
        loss = bptt_epoch(self.net, self.C, self.x, self.named, self.by, self.truncate, self.codes, w).cpu().numpy()
        if not self.keep_best(epoch, loss):
            return None
        clip_per_member(self.params, K.GRAD_CLIP)
        self.step(self.codes.grad if self.codes is not None else None)
        return loss, self.best.loss

    def keep_best(self, epoch: int, loss: np.ndarray, start: tuple | None = None) -> bool:
        """Best-so-far, then send back the seeds that blew up (``recover``); False when no seed can
        go on.  ``start``: (weights, Adam moments) as the epoch started, for a loss known only after
        its steps (mini-batches): those are what a new best keeps (else the parameters now)."""
        weights, moments = start if start is not None else (None, None)
        improved = self.best.update(epoch, loss, weights)
        back = np.zeros_like(improved)
        if self.recovery is not None:
            self.recovery.keep(improved, moments)
            back = self.recovery.check(epoch, loss, self.best)
        return bool(np.any(np.isfinite(loss) | back))

    def step(self, dC: torch.Tensor | None, rows: torch.Tensor | None = None) -> None:
        """One Adam step of the weights (and of the take codes from ``dC``), each seed's scaled by ``recover``."""
        lr = self.opt.param_groups[0]["lr"]
        before = self.recovery.before_step() if self.recovery is not None else None
        self.opt.step()
        if self.recovery is not None:
            self.recovery.after_step(before)
        if self.codes is not None:
            self.codes.step(dC, self.recovery.code_lr(lr) if self.recovery is not None else lr, rows)

    def weight(self, B: int):
        """The per-step loss weights of a batch of B takes (None: the mean over steps and takes)."""
        if not self.prefix_loss:
            return None
        return prefix_weights(self.x.shape[2], B, self.prefix_share).to(device=self.x.device, dtype=self.x.dtype)

    def class_vectors(self, rows: torch.Tensor) -> torch.Tensor:
        """(E, n, K) class vectors of the takes ``rows``: their take codes, else their one-hots."""
        return self.codes.C[:, rows] if self.codes is not None else self.C[rows].expand(self.net.E, -1, -1)

    def minibatch_epoch(self, epoch: int):
        """``batch``: one Adam step per mini-batch, in an order seeded by the run's first seed and
        the epoch (a resumed run draws the same).  The epoch's loss is the mean of its batches'
        losses (each taken by its step's forward pass, weighted by the batch's takes), and the
        weights, take codes and Adam moments best-so-far keeps for it are those the epoch started
        from (copied then: O(parameters)).  No pass over the whole set of its own: it cost a
        third of the epoch (5-shot, bench/results/training_recipe.md "The epoch's loss from its own batches")."""
        N = self.x.shape[1]
        start = ([t.detach().clone() for t in self.tracked], self.recovery.moments() if self.recovery is not None else None)
        order = torch.randperm(N, generator=torch.Generator().manual_seed(self.seed_list[0] * 1_000_003 + epoch))
        if self.codes is not None:
            self.codes.t += 1  # one step per take per epoch (TakeCodes.step)
        loss = torch.zeros(self.net.E, dtype=torch.float64)
        for rows in order.to(self.x.device).split(self.batch):
            C, x, w = self.class_vectors(rows), self.x[:, rows], self.weight(len(rows))
            batch_loss, grads, dC, _ = gradients(self.by, self.net, C, x, self.truncate, self.codes is not None, w)
            loss += batch_loss.detach().cpu().double() * (len(rows) / N)
            for name, p in self.named:
                p.grad = grads[name]
            clip_per_member(self.params, K.GRAD_CLIP)
            self.step(dC, rows)
        loss = loss.numpy()
        if not self.keep_best(epoch, loss, start):
            return None
        return loss, self.best.loss

    def write(self, done: int, final: bool = False) -> None:
        best = self.best
        finite = np.isfinite(best.loss)
        if not finite.any():
            return
        if final:  # only the seeds that ever had a finite loss
            best = _only(best, finite)
        seeds = [s for s, f in zip(self.seed_list, finite) if f] if final else self.seed_list
        n = len(self.params)
        backs = None
        if self.recovery is not None:  # the epochs each seed went back to its best (recover)
            backs = [b for b, f in zip(self.recovery.backs, finite) if f] if final else self.recovery.backs
        codes = {TAKE_CODES: self.codes.onehot + best.weights[n]} if self.codes is not None else None
        write_checkpoints(
            self.out,
            self.cfg,
            seeds,
            best.weights[:n],
            self.info,
            lambda i: {
                "best_epoch": int(best.epoch[i]),
                "min_loss": float(best.loss[i]),
                "epochs_done": done,
                "loss_history": [round(float(v), 7) if np.isfinite(v) else None for v in best.history[:done, i]],
                **({"went_back_at": backs[i]} if backs is not None else {}),
            },
            codes,
        )

    def state(self, done: int):
        adam, step = torch_adam_tensors(self.opt, self.names)
        codes = self.codes.state() if self.codes is not None else {}
        meta: dict = {"adam_step": step}
        if self.recovery is not None:
            codes = {**codes, **self.recovery.state(self.names)}
            meta["went_back_at"] = self.recovery.backs
        return {**{f"param.{n}": p for n, p in self.named}, **adam, **self.best.state(self.tracked_names, done), **codes}, meta

    def restore(self, tensors, meta: dict, done: int) -> None:
        copy_into(self.params, tensors, "param.", self.names)
        restore_torch_adam(self.opt, self.names, tensors, meta.get("adam_step", 0.0))
        self.best.restore(tensors, self.tracked_names, done)
        if self.codes is not None:
            self.codes.restore(tensors)
        if self.recovery is not None:
            self.recovery.restore(tensors, self.names, meta.get("went_back_at", [[] for _ in self.seed_list]))

    def result(self, done: int, wall: float, interrupted: bool, resumed_from: int | None) -> TrainResult:
        b = self.best
        return TrainResult(
            self.out,
            self.cfg,
            self.seed_list,
            [float(v) for v in b.loss],
            [int(v) for v in b.epoch],
            done,
            wall,
            interrupted,
            b.history[:done],
            lr=float(self.lr),
            truncate=self.truncate,
            augment=self.identity.get("augment"),
            resumed_from=resumed_from,
            went_back_at=[list(b) for b in self.recovery.backs] if self.recovery is not None else None,
        )

    def diverged(self, epoch: int) -> Exception:
        kept = np.isfinite(self.best.loss).any()
        return TrainingDiverged(
            f"training diverged: the loss of every seed is not finite at epoch {epoch + 1} (lr {self.lr:g}); "
            + (f"the last finite checkpoints are in {self.out}; " if self.out and kept else "nothing finite to keep; ")
            + "try a smaller --lr"
        )
