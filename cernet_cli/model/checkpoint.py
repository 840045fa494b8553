"""Checkpoints (safetensors weights + a JSON config, never pickle) and the trained motor memory.

A run folder written by ``cernet train`` holds, for each seed s,
  seed_<s>.safetensors   the weights of that network
  seed_<s>.json          its config: model, data scaling, class names, training settings, seed,
                         best epoch, loss history
and ``run.json``, the summary of the run.  ``load_model(DIR)`` takes the lowest-loss seed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from cernet_cli.constants import SCALE_RANGE
from cernet_cli.data.dataset import atomic_write
from cernet_cli.model.network import CERNet, ModelConfig

FORMAT = "cernet-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded; the message says why."""


@dataclass
class Scaler:
    """One global min/max over all axes -> [-0.9, 0.9] (the authors' scaling)."""
    lo: float
    hi: float

    @classmethod
    def fit(cls, x: np.ndarray) -> "Scaler":
        lo, hi = float(np.min(x)), float(np.max(x))
        if hi - lo < 1e-9:
            raise ValueError("the trajectories do not move: cannot scale a constant dataset")
        return cls(lo, hi)

    @property
    def gain(self) -> float:
        return 2 * SCALE_RANGE / (self.hi - self.lo)

    def to_norm(self, x):
        return (x - self.lo) * self.gain - SCALE_RANGE

    def from_norm(self, x):
        return (x + SCALE_RANGE) / self.gain + self.lo


def save_checkpoint(path: Path, net: CERNet, member: int, info: dict) -> Path:
    """Write member ``member`` of ``net`` to ``path`` (.safetensors) and its ``.json`` beside it."""
    path = Path(path).with_suffix(".safetensors")
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {name: p.detach()[member].cpu().contiguous() for name, p in net.named_parameters()}
    meta = {"format": FORMAT, "model": net.cfg.to_dict(), **info}
    atomic_write(path, lambda tmp: save_file(tensors, tmp, metadata={"format": FORMAT}))
    atomic_write(path.with_suffix(".json"), lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=1)))
    return path


def _resolve(path: Path, seed: int | None) -> Path:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such model (give a run folder from `cernet train` or a .safetensors file)")
    if path.is_file():
        return path
    ckpts = sorted(path.glob("seed_*.safetensors"))
    if not ckpts:
        raise CheckpointError(f"{path}: no seed_*.safetensors checkpoints in this folder")
    if seed is not None:
        want = path / f"seed_{seed:02d}.safetensors"
        if not want.exists():
            have = ", ".join(p.stem.split("_")[1] for p in ckpts)
            raise CheckpointError(f"{path}: no checkpoint for seed {seed} (have {have})")
        return want
    best, best_loss = None, float("inf")
    for p in ckpts:
        try:
            loss = float(json.loads(p.with_suffix(".json").read_text())["min_loss"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if loss < best_loss:
            best, best_loss = p, loss
    if best is None:
        raise CheckpointError(f"{path}: none of the checkpoints has a readable seed_*.json config")
    return best


def load_checkpoint(path: Path, seed: int | None = None, device: str = "cpu") -> tuple[CERNet, dict]:
    ck = _resolve(Path(path), seed)
    if ck.suffix != ".safetensors":
        raise CheckpointError(f"{ck}: expected a .safetensors checkpoint")
    cfg_path = ck.with_suffix(".json")
    try:
        meta = json.loads(cfg_path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{ck}: its config {cfg_path.name} is missing beside it") from None
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{cfg_path}: not a readable JSON config ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{cfg_path}: not a cernet checkpoint config (format {meta.get('format') if isinstance(meta, dict) else None!r})")
    try:
        cfg = ModelConfig(**meta["model"])
        Scaler(**meta["scaler"])
        classes = list(meta["classes"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{cfg_path}: incomplete or invalid config ({e})") from None
    if len(classes) != cfg.n_classes:
        raise CheckpointError(f"{cfg_path}: {len(classes)} class names for a model of {cfg.n_classes} classes")
    try:
        tensors = load_file(str(ck))
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{ck}: corrupt or truncated weights ({e})") from None
    net = CERNet(cfg, 1)
    expected = {name: tuple(p.shape[1:]) for name, p in net.named_parameters()}
    got = {k: tuple(v.shape) for k, v in tensors.items()}
    if set(expected) != set(got) or any(expected[k] != got[k] for k in expected):
        diff = sorted(k for k in set(expected) | set(got) if expected.get(k) != got.get(k))
        raise CheckpointError(f"{ck}: weights do not match the config {cfg.nodes} "
                              f"(mismatched: {', '.join(diff[:4])}{'...' if len(diff) > 4 else ''})")
    with torch.no_grad():
        for name, p in net.named_parameters():
            p.copy_(tensors[name].unsqueeze(0))
    meta["path"] = str(ck)
    return net.to(device), meta
