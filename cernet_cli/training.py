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
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from . import constants as K
from .bptt import loss_and_grads
from .checkpoint import Scaler, save_checkpoint
from .dataset import Dataset, load_dataset
from .model import CERNet, ModelConfig, n_params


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


def train(data: Dataset | str = "builtin", preset: str | ModelConfig = "F", seeds: int | list[int] = 1,
          epochs: int = K.EPOCHS, lr: float = K.LEARNING_RATE, out: str | Path | None = None,
          device: str = "cpu", activation: str = "tanh", seed_offset: int = 0,
          progress: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
          save_every: int = 500, dtype: torch.dtype = torch.float32, autograd: bool = False,
          truncate: int | None = None) -> TrainResult:
    """Train ``seeds`` networks of ``preset`` on ``data``; write checkpoints to ``out`` if given.

    ``truncate`` K trains by truncated BPTT in chunks of K steps (None: full BPTT, the paper).

    On Ctrl-C the best checkpoints so far are written and the result is returned with
    ``interrupted=True`` (the caller decides whether to re-raise).
    """
    if truncate is not None and autograd:
        raise ValueError("truncate is implemented in the hand-written BPTT only (autograd=False)")
    ds = load_dataset(data)
    cfg = preset if isinstance(preset, ModelConfig) else ModelConfig.from_preset(preset, activation=activation)
    cfg.n_classes = len(ds.classes)
    seed_list = list(range(seed_offset, seed_offset + seeds)) if isinstance(seeds, int) else list(seeds)
    scaler = Scaler.fit(ds.trajectories)
    torch.manual_seed(seed_list[0])

    net = init_ensemble(cfg, seed_list).to(device=device, dtype=dtype)
    x = torch.as_tensor(scaler.to_norm(ds.trajectories.astype(np.float64)), dtype=dtype, device=device).unsqueeze(0)
    C = torch.nn.functional.one_hot(torch.as_tensor(ds.class_index, device=device), len(ds.classes)).to(dtype)
    named = list(net.named_parameters())
    params = [p for _, p in named]
    opt = torch.optim.Adam(params, lr=lr, betas=K.ADAM_BETAS, eps=K.ADAM_EPS)

    E = len(seed_list)
    best = [p.detach().clone() for p in params]
    best_loss = np.full(E, np.inf)
    best_epoch = np.zeros(E, dtype=int)
    history = np.zeros((epochs, E), dtype=np.float32)
    out = Path(out) if out is not None else None
    info = {"classes": ds.classes, "scaler": {"lo": scaler.lo, "hi": scaler.hi}, "dt": ds.dt, "steps": ds.steps,
            "data": {"source": ds.metadata.get("source"), "n": len(ds)},
            "training": {"lr": lr, "epochs": epochs, "betas": K.ADAM_BETAS, "adam_eps": K.ADAM_EPS,
                         "grad_clip": K.GRAD_CLIP, "loss": "mean over steps and sequences of Eq. 7",
                         "device": device, "truncate": truncate}}

    def write(done: int):
        if out is None:
            return
        snap = CERNet(cfg, E)
        with torch.no_grad():
            for q, b in zip(snap.parameters(), best):
                q.copy_(b.cpu())
        for i, s in enumerate(seed_list):
            save_checkpoint(out / f"seed_{s:02d}", snap, i, {
                **info, "seed": s, "best_epoch": int(best_epoch[i]), "min_loss": float(best_loss[i]),
                "epochs_done": done, "loss_history": [round(float(v), 7) for v in history[:done, i]]})

    t0, done, interrupted = time.perf_counter(), 0, False
    try:
        for epoch in range(epochs):
            if autograd:                                         # reference path
                _, terms, _ = net(C, x)
                per_seed = terms.mean(dim=(1, 2))                # (E,)
                opt.zero_grad(set_to_none=False)
                per_seed.sum().backward()
            else:                                                # hand-written BPTT (bptt.py)
                per_seed, grads, _, _ = loss_and_grads(net, C.expand(E, -1, -1), x, truncate=truncate)
                for name, p in named:
                    p.grad = grads[name]
            l = per_seed.detach().cpu().numpy()
            history[epoch] = l
            improved = l < best_loss
            if improved.any():                                   # keep the weights that gave this loss
                m = torch.as_tensor(improved, device=device)
                with torch.no_grad():
                    for b, p in zip(best, params):
                        b[m] = p.detach()[m]
                best_loss[improved] = l[improved]
                best_epoch[improved] = epoch
            clip_per_member(params, K.GRAD_CLIP)
            opt.step()
            done = epoch + 1
            if progress is not None:
                progress(done, l, best_loss)
            if save_every and done % save_every == 0:
                write(done)
    except KeyboardInterrupt:
        interrupted = True
    wall = time.perf_counter() - t0
    write(done)
    res = TrainResult(out, cfg, seed_list, [float(v) for v in best_loss], [int(v) for v in best_epoch],
                      done, wall, interrupted, history[:done], lr=float(lr), truncate=truncate)
    if out is not None:
        (out / "run.json").write_text(json.dumps(res.summary(), indent=2))
    return res
