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

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from cernet_cli import constants as K
from cernet_cli.data.dataset import Dataset, load_dataset
from cernet_cli.model.bptt import loss_and_grads
from cernet_cli.model.checkpoint import Scaler, save_checkpoint
from cernet_cli.model.network import CERNet, ModelConfig, n_params


@dataclass
class TrainResult:
    out: Path | None
    config: ModelConfig
    seeds: list[int]
    min_loss: list[float]
    best_epoch: list[int]
    epochs_done: int
    wall_s: float
    interrupted: bool = False
    history: np.ndarray = field(default=None, repr=False)    # (epochs, seeds)
    lr: float | None = None
    truncate: int | None = None

    @property
    def best_seed(self) -> int:
        return self.seeds[int(np.argmin(self.min_loss))]

    def summary(self) -> dict:
        return {
            "preset": self.config.preset, "nodes": self.config.nodes, "tau": self.config.tau,
            "alpha": self.config.alpha, "activation": self.config.activation, "lr": self.lr,
            "truncate": self.truncate,
            "params": n_params(self.config), "epochs": self.epochs_done, "wall_s": round(self.wall_s, 2),
            "epochs_per_s": round(self.epochs_done / max(self.wall_s, 1e-9), 3),
            "interrupted": self.interrupted, "best_seed": self.best_seed,
            "out": str(self.out) if self.out else None,
            "seeds": [{"seed": s, "best_epoch": e, "min_loss": l}
                      for s, e, l in zip(self.seeds, self.best_epoch, self.min_loss)],
        }


def init_ensemble(cfg: ModelConfig, seeds: list[int]) -> CERNet:
    """An ensemble whose member i is exactly the network seed ``seeds[i]`` would give alone."""
    net = CERNet(cfg, len(seeds))
    with torch.no_grad():
        for i, s in enumerate(seeds):
            one = CERNet(cfg, 1, generator=torch.Generator().manual_seed(int(s)))
            for p, q in zip(net.parameters(), one.parameters()):
                p[i].copy_(q[0])
    return net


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


class BestSoFar:
    """Per seed: the lowest loss seen, its epoch, and the weights that gave it."""

    def __init__(self, params, epochs: int):
        self.params = params
        E = params[0].shape[0]
        self.weights = [p.detach().clone() for p in params]
        self.loss = np.full(E, np.inf)
        self.epoch = np.zeros(E, dtype=int)
        self.history = np.zeros((epochs, E), dtype=np.float32)

    def update(self, epoch: int, loss: np.ndarray) -> None:
        self.history[epoch] = loss
        improved = loss < self.loss
        if improved.any():
            m = torch.as_tensor(improved, device=self.params[0].device)
            with torch.no_grad():
                for b, p in zip(self.weights, self.params):
                    b[m] = p.detach()[m]
            self.loss[improved] = loss[improved]
            self.epoch[improved] = epoch


def write_checkpoints(out: Path | None, cfg: ModelConfig, seed_list: list[int], best: BestSoFar, info: dict,
                      done: int) -> None:
    """One checkpoint per seed (its best weights so far) in ``out``."""
    if out is None:
        return
    snap = CERNet(cfg, len(seed_list))
    with torch.no_grad():
        for q, b in zip(snap.parameters(), best.weights):
            q.copy_(b.cpu())
    for i, s in enumerate(seed_list):
        save_checkpoint(out / f"seed_{s:02d}", snap, i, {
            **info, "seed": s, "best_epoch": int(best.epoch[i]), "min_loss": float(best.loss[i]),
            "epochs_done": done, "loss_history": [round(float(v), 7) for v in best.history[:done, i]]})


def bptt_epoch(net: CERNet, C: torch.Tensor, x: torch.Tensor, named, autograd: bool = False,
               truncate: int | None = None) -> torch.Tensor:
    """Gradients of Eq. 7 into every parameter's ``.grad``; returns the per-seed loss (E,)."""
    if autograd:                                             # reference path
        _, terms, _ = net(C, x)
        per_seed = terms.mean(dim=(1, 2))                    # (E,)
        for _, p in named:
            p.grad = None
        per_seed.sum().backward()
        return per_seed.detach()
    per_seed, grads, _, _ = loss_and_grads(net, C.expand(net.E, -1, -1), x, truncate=truncate)   # bptt.py
    for name, p in named:
        p.grad = grads[name]
    return per_seed.detach()


def train(data: Dataset | str = "builtin", preset: str | ModelConfig = "F", seeds: int | list[int] = 1,
          epochs: int = K.EPOCHS, lr: float = K.LEARNING_RATE, out: str | Path | None = None,
          device: str = "cpu", activation: str = "tanh", seed_offset: int = 0,
          progress: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
          save_every: int = 500, dtype: torch.dtype = torch.float32, autograd: bool = False,
          truncate: int | None = None, threads: int | None = None, schedule: str = "constant",
          warmup: int = 0, alpha_decay: float | None = None) -> TrainResult:
    """Train ``seeds`` networks of ``preset`` on ``data``; write checkpoints to ``out`` if given.

    ``truncate`` K trains by truncated BPTT in chunks of K steps (None: full BPTT, the paper).
    ``threads``: torch's intra-op threads (default: the policy of ``cernet_cli.compute``).
    ``schedule`` / ``warmup`` / ``alpha_decay``: the per-epoch learning rate and posterior-feedback
    schedules of ``training/schedules.py`` (defaults: constant ``lr``, constant alpha).

    On Ctrl-C the best checkpoints so far are written and the result is returned with
    ``interrupted=True`` (the caller decides whether to re-raise).
    """
    from cernet_cli.compute import apply_threads, model_work
    if truncate is not None and autograd:
        raise ValueError("truncate is implemented in the hand-written BPTT only (autograd=False)")
    ds = load_dataset(data)
    cfg = preset if isinstance(preset, ModelConfig) else ModelConfig.from_preset(preset, activation=activation)
    cfg.n_classes = len(ds.classes)
    seed_list = list(range(seed_offset, seed_offset + seeds)) if isinstance(seeds, int) else list(seeds)
    apply_threads(model_work(cfg.nodes, len(seed_list), len(ds)), threads)
    scaler = Scaler.fit(ds.trajectories)
    torch.manual_seed(seed_list[0])

    net = init_ensemble(cfg, seed_list).to(device=device, dtype=dtype)
    x = torch.as_tensor(scaler.to_norm(ds.trajectories.astype(np.float64)), dtype=dtype, device=device).unsqueeze(0)
    C = torch.nn.functional.one_hot(torch.as_tensor(ds.class_index, device=device), len(ds.classes)).to(dtype)
    named = list(net.named_parameters())
    params = [p for _, p in named]
    opt = torch.optim.Adam(params, lr=lr, betas=K.ADAM_BETAS, eps=K.ADAM_EPS)
    best = BestSoFar(params, epochs)
    out = Path(out) if out is not None else None
    info = {"classes": ds.classes, "scaler": {"lo": scaler.lo, "hi": scaler.hi}, "dt": ds.dt, "steps": ds.steps,
            "data": {"source": ds.metadata.get("source"), "n": len(ds)},
            "training": {"lr": lr, "epochs": epochs, "betas": K.ADAM_BETAS, "adam_eps": K.ADAM_EPS,
                         "grad_clip": K.GRAD_CLIP, "loss": "mean over steps and sequences of Eq. 7",
                         "device": device, "truncate": truncate}}
    from cernet_cli.training.schedules import EpochSchedule
    sched = EpochSchedule(opt, net, epochs, lr, schedule, warmup, alpha_decay)    # lr and alpha per epoch
    info["training"].update(sched.to_dict())

    t0, done, interrupted = time.perf_counter(), 0, False
    try:
        for epoch in range(epochs):
            sched(epoch)
            loss = bptt_epoch(net, C, x, named, autograd, truncate).cpu().numpy()
            best.update(epoch, loss)
            clip_per_member(params, K.GRAD_CLIP)
            opt.step()
            done = epoch + 1
            if progress is not None:
                progress(done, loss, best.loss)
            if save_every and done % save_every == 0:
                write_checkpoints(out, cfg, seed_list, best, info, done)
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    write_checkpoints(out, cfg, seed_list, best, info, done)
    res = TrainResult(out, cfg, seed_list, [float(v) for v in best.loss], [int(v) for v in best.epoch],
                      done, wall, interrupted, best.history[:done], lr=float(lr), truncate=truncate)
    if out is not None:
        (out / "run.json").write_text(json.dumps(res.summary(), indent=2))
    return res
