"""The training loop of the reference rule (``reference.py``): seeds batched, checkpoints, Ctrl-C.

``cernet train --rule reference`` lands here (through ``bptt_adam.train``).  The run folder is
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

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from cernet_cli import constants as K
from cernet_cli.data.dataset import Dataset, load_dataset
from cernet_cli.model.checkpoint import Scaler, save_checkpoint
from cernet_cli.model.network import CERNet, ModelConfig
from cernet_cli.training.bptt_adam import BestSoFar, TrainResult
from cernet_cli.training.reference import ReferenceConfig, ReferenceRule, init_network
from cernet_cli.training.resume import ResumeError, clear_state, copy_into, load_state, save_state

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
        s.update(rule="reference", lr=None, reference=self.reference,
                 loss={"min_loss": LOSS_OURS, "min_loss_released": LOSS_RELEASED})
        for row, mr, ll, llr in zip(s["seeds"], self.min_loss_released, self.last_loss, self.last_loss_released):
            row.update(min_loss_released=mr, last_loss=ll, last_loss_released=llr)
        return s


class _Record:
    """Per seed: both losses per epoch, their minima, and (keep='best') the weights of the best epoch."""

    def __init__(self, params, epochs: int):
        self.best = BestSoFar(params, epochs)          # over the released loss: the run's reported minimum
        self.ours = np.zeros((epochs, params[0].shape[0]), dtype=np.float32)
        self.min_ours = np.full(params[0].shape[0], np.inf)
        self.done = 0

    def update(self, epoch: int, ours: np.ndarray, released: np.ndarray) -> None:
        self.best.update(epoch, released)
        self.ours[epoch] = ours
        self.min_ours = np.minimum(self.min_ours, ours)
        self.done = epoch + 1

    def seed_info(self, i: int) -> dict:
        d, h, r = self.done, self.ours[:self.done, i], self.best.history[:self.done, i]
        return {"best_epoch": int(self.best.epoch[i]), "min_loss": float(self.min_ours[i]),
                "min_loss_released": float(self.best.loss[i]), "epochs_done": d,
                "last_loss": float(h[-1]) if d else None, "last_loss_released": float(r[-1]) if d else None,
                "loss_history": [round(float(v), 8) for v in h],
                "loss_history_released": [round(float(v), 8) for v in r]}


def _write(out: Path | None, cfg: ModelConfig, seeds: list[int], weights, rec: _Record, info: dict) -> None:
    if out is None:
        return
    snap = CERNet(cfg, len(seeds))
    with torch.no_grad():
        for q, w in zip(snap.parameters(), weights):
            q.copy_(w.detach().cpu())
    for i, s in enumerate(seeds):
        save_checkpoint(out / f"seed_{s:02d}", snap, i, {**info, "seed": s, **rec.seed_info(i)})


def _info(ds, scaler, rule: ReferenceRule, epochs: int, device: str) -> dict:
    rc = rule.rc
    return {"classes": ds.classes, "scaler": {"lo": scaler.lo, "hi": scaler.hi}, "dt": ds.dt, "steps": ds.steps,
            "data": {"source": ds.metadata.get("source"), "n": len(ds)},
            "training": {"rule": "reference", "epochs": epochs, "reference": rc.to_dict(), "lrs": rule.lrs,
                         "alpha_x0": rule.alpha_x0, "alpha_x_zero_at_epoch": rule.decay_end_epoch,
                         "betas": list(rule.adam.betas), "adam_eps": rule.adam.eps, "grad_clip": rc.clip,
                         "loss": {"min_loss": LOSS_OURS, "min_loss_released": LOSS_RELEASED},
                         "kept": rc.keep, "device": device}}


def train_reference(data: Dataset | str = "builtin", preset: str | ModelConfig = "F", seeds: int | list[int] = 1,
                    epochs: int = K.EPOCHS, out: str | Path | None = None, device: str = "cpu",
                    activation: str = "leaky_relu", seed_offset: int = 0,
                    progress: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
                    save_every: int = 500, dtype: torch.dtype = torch.float32,
                    reference: ReferenceConfig | None = None, threads: int | None = None,
                    resume: bool = False) -> ReferenceResult:
    """Train ``seeds`` networks of ``preset`` by the released regime; checkpoints in ``out`` if given.

    ``progress(done, loss (E,), min loss so far (E,))`` after every epoch, in our normalisation.
    On Ctrl-C the checkpoints so far are written and the result has ``interrupted=True``.
    ``resume=True`` continues the run in ``out`` from its resume state (``training/resume.py``).
    """
    from cernet_cli.compute import apply_threads, model_work
    rc = reference or ReferenceConfig()
    ds = load_dataset(data)
    cfg = preset if isinstance(preset, ModelConfig) else ModelConfig.from_preset(preset, activation=activation)
    cfg.n_classes = len(ds.classes)
    seed_list = list(range(seed_offset, seed_offset + seeds)) if isinstance(seeds, int) else list(seeds)
    apply_threads(model_work(cfg.nodes, len(seed_list), len(ds)), threads)
    scaler = Scaler.fit(ds.trajectories)
    net = init_network(cfg, seed_list, rc).to(device=device, dtype=dtype)
    x = torch.as_tensor(scaler.to_norm(ds.trajectories.astype(np.float64)), dtype=dtype, device=device).unsqueeze(0)
    C = torch.nn.functional.one_hot(torch.as_tensor(ds.class_index, device=device), len(ds.classes)).to(dtype)
    rule = ReferenceRule(net, C, x, epochs, rc)
    rec = _Record(list(net.parameters()), epochs)
    out = Path(out) if out is not None else None
    info = _info(ds, scaler, rule, epochs, device)
    from cernet_cli.training.bptt_adam import data_identity
    info["data"] = data_identity(data, ds)          # the resolved file and a content hash, as BPTT runs record
    state = _ResumeState(out, rule, rec, {"rule": "reference", "model": cfg.to_dict(), "seeds": seed_list,
                                          "dtype": str(dtype), **info})
    start = state.load() if resume else 0

    def write():
        _write(out, cfg, seed_list, rec.best.weights if rc.keep == "best" else list(net.parameters()), rec, info)

    t0, interrupted = time.perf_counter(), False
    try:
        for epoch in range(start, epochs):
            p = rule.forward(epoch)                   # losses of the current weights, and their deltas
            ours = p.loss.cpu().numpy()
            rec.update(epoch, ours, p.loss_released.cpu().numpy())
            rule.update(p)
            if progress is not None:
                progress(rec.done, ours, rec.min_ours)
            if save_every and rec.done % save_every == 0:
                write()
                state.save(state.wall_before + time.perf_counter() - t0)
    except KeyboardInterrupt:
        interrupted = True
    wall = state.wall_before + time.perf_counter() - t0
    from cernet_cli.robot.signals import deferred
    with deferred():                                  # a second signal cannot cut the last save short
        write()
        if interrupted:
            state.save(wall)                          # Ctrl-C loses nothing: resume goes on from here
        else:
            clear_state(out)
    info_i = [rec.seed_info(i) for i in range(len(seed_list))]
    res = ReferenceResult(out, cfg, seed_list, [r["min_loss"] for r in info_i], [r["best_epoch"] for r in info_i],
                          rec.done, wall, interrupted, rec.ours[:rec.done], lr=None, truncate=None,
                          resumed_from=start if resume else None,
                          min_loss_released=[r["min_loss_released"] for r in info_i],
                          last_loss=[r["last_loss"] for r in info_i],
                          last_loss_released=[r["last_loss_released"] for r in info_i],
                          history_released=rec.best.history[:rec.done], reference=rc.to_dict())
    if out is not None:
        (out / "run.json").write_text(json.dumps(res.summary(), indent=2))
    return res


class _ResumeState:
    """The reference run's resume state: weights, the hand-written Adam's moments and step, the record."""

    def __init__(self, out: Path | None, rule: ReferenceRule, rec: _Record, settings: dict):
        self.out, self.rule, self.rec, self.settings = out, rule, rec, settings
        self.names = list(rule.params)
        self.wall_before = 0.0

    def save(self, wall: float) -> None:
        r, a, d = self.rule, self.rule.adam, self.rec.done
        tensors = {**{f"param.{n}": p for n, p in r.params.items()}, **{f"adam.m.{n}": a.m[n] for n in self.names},
                   **{f"adam.v.{n}": a.v[n] for n in self.names},
                   **self.rec.best.state(self.names, d, history="history_released"),
                   "history": torch.as_tensor(self.rec.ours[:d]), "min_ours": torch.as_tensor(self.rec.min_ours)}
        save_state(self.out, d, tensors, {"adam_t": a.t, "wall_s": wall}, self.settings)

    def load(self) -> int:
        if self.out is None:
            raise ResumeError("resume needs the run folder (out) the run was writing")
        done, t, meta = load_state(self.out, self.settings)
        r, a, rec = self.rule, self.rule.adam, self.rec
        copy_into(r.params, t, "param.", self.names)
        copy_into(a.m, t, "adam.m.", self.names)
        copy_into(a.v, t, "adam.v.", self.names)
        rec.best.restore(t, self.names, done, history="history_released")
        a.t = int(meta["adam_t"])
        rec.ours[:done] = t["history"].numpy()
        rec.min_ours[:] = t["min_ours"].numpy()
        rec.done = done
        self.wall_before = float(meta.get("wall_s", 0.0))
        return done
