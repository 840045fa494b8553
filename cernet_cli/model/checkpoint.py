"""Checkpoints (safetensors weights + a JSON config, never pickle) and the trained motor memory.

A run folder written by ``cernet train`` holds, for each seed s,
  seed_<s>.safetensors   the weights of that network
  seed_<s>.json          its config: model, data scaling, class names, training settings, seed,
                         best epoch, loss history
(with ``--take-codes``, the safetensors file also holds ``take_codes`` (N, K): the class vector
learnt for each of the N training takes, whose labels the JSON lists as ``take_code_labels``)
and ``run.json``, the summary of the run.  ``load_model(DIR)`` takes the lowest-loss seed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from cernet_cli import readers
from cernet_cli.constants import MAX_STEPS, SCALE_RANGE
from cernet_cli.files import atomic_write
from cernet_cli.model.network import CERNet, ModelConfig, n_params

FORMAT = "cernet-checkpoint/1"
MAX_PARAMS = 50_000_000  # per network: far above preset F; a config claiming more is refused


MAX_SCALE_M = 1000.0  # |scaler lo/hi| a checkpoint may claim (m)


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded; the message says why."""


@dataclass
class Scaler:
    """One global min/max over all axes -> [-0.9, 0.9] (the authors' scaling)."""

    lo: float
    hi: float

    def __post_init__(self):
        if (
            isinstance(self.lo, bool)
            or isinstance(self.hi, bool)
            or not all(isinstance(v, (int, float)) for v in (self.lo, self.hi))
        ):
            raise ValueError(f"scaler lo/hi must be numbers, got {self.lo!r}, {self.hi!r}")
        self.lo, self.hi = float(self.lo), float(self.hi)
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and self.hi - self.lo >= 1e-9):
            raise ValueError(f"scaler needs finite lo < hi, got lo {self.lo}, hi {self.hi}")
        if max(abs(self.lo), abs(self.hi)) > MAX_SCALE_M:  # positions are metres (datasets: <= 10 m)
            raise ValueError(f"scaler lo {self.lo:g}, hi {self.hi:g} m: beyond {MAX_SCALE_M:g} m, not a robot's workspace")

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


TAKE_CODES = "take_codes"  # the optional (N, K) tensor of per-take class vectors


def save_checkpoint(path: Path, net: CERNet, member: int, info: dict, extra: dict | None = None) -> Path:
    """Write member ``member`` of ``net`` to ``path`` (.safetensors) and its ``.json`` beside it;
    ``extra``: more ensemble tensors (E, ...) stored beside the weights (``TAKE_CODES``)."""
    path = Path(path).with_suffix(".safetensors")
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {name: p.detach()[member].cpu().contiguous() for name, p in net.named_parameters()}
    tensors.update({k: v.detach()[member].cpu().contiguous() for k, v in (extra or {}).items()})
    meta = {"format": FORMAT, "model": net.cfg.to_dict(), **info}
    text = json.dumps(meta, indent=1)

    def both(tmp_json):  # both written before either is renamed: a full disk keeps the old pair
        Path(tmp_json).write_text(text)
        atomic_write(path, lambda tmp: save_tensors(tensors, tmp, {"format": FORMAT}))

    atomic_write(path.with_suffix(".json"), both)
    return path


def save_tensors(tensors: dict, path, metadata: dict | None = None) -> None:
    """``safetensors.torch.save_file``, with its I/O failures (a full disk: SafetensorError
    "IoError(Os { code: 28 ...") raised as the OSError they are, so every command says them in one line."""
    import errno
    import os
    import re

    try:
        save_file(tensors, str(path), metadata=metadata)
    except SafetensorError as e:
        m = re.search(r"(?:code: |os error )(\d+)", str(e))
        code = int(m.group(1)) if m else errno.EIO
        raise OSError(code, os.strerror(code), str(path)) from None


def _resolve(path: Path, seed: int | None) -> Path:
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such model (give a run folder from `cernet train` or a .safetensors file)")
    if path.is_file():
        return path
    ckpts = sorted(path.glob("seed_*.safetensors"))
    if not ckpts:
        from cernet_cli.files import is_held
        from cernet_cli.run_layout import LOCK

        if is_held(path / LOCK):  # cernet train is writing it and has saved nothing yet
            raise CheckpointError(
                f"{path} is still training and holds no checkpoint yet (the first is saved after its "
                "--save-every epochs, or at its end): wait for it, then its best-so-far loads"
            )
        raise CheckpointError(f"{path}: no seed_*.safetensors checkpoints in this folder")
    if seed is not None:
        want = path / f"seed_{seed:02d}.safetensors"
        if not want.exists():
            have = ", ".join(p.stem.split("_")[1] for p in ckpts)
            raise CheckpointError(f"{path}: no checkpoint for seed {seed} (have {have})")
        return want
    listed = _run_seeds(path)
    if listed is not None:  # a run folder is one run: only its own seeds count
        ckpts = [p for p in ckpts if p.stem in listed] or ckpts
    best, best_loss = None, float("inf")
    for p in ckpts:
        try:
            if not p.with_suffix(".json").is_file():
                continue
            loss = float(readers.read_json(p.with_suffix(".json"), "seed config")["min_loss"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if loss < best_loss:
            best, best_loss = p, loss
    if best is None:
        raise CheckpointError(f"{path}: none of the checkpoints has a readable seed_*.json config")
    return best


def _run_seeds(folder: Path) -> set[str] | None:
    """The checkpoint names run.json lists (seed_NN), when it is there and readable."""
    run = folder / "run.json"
    try:
        if not run.is_file():
            return None
        seeds = readers.read_json(run, "run summary")["seeds"]
        return {f"seed_{int(s['seed']):02d}" for s in seeds}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _check_meta(meta: dict, cfg: ModelConfig, where: Path) -> list[str]:
    """Refuse, before allocating anything, a config that cannot be right; -> the class names."""
    readers.fields(meta, str(where), {"data": ("dict", {})}, CheckpointError)  # data.source may be null
    for k in ("n_classes", "output_dim"):
        v = getattr(cfg, k)
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 100_000:
            raise CheckpointError(f"{where}: model.{k} must be a whole number 1..100000, got {readers.short(v)}")
    if n_params(cfg) > MAX_PARAMS:
        raise CheckpointError(
            f"{where}: the config claims {cfg.nodes} ({n_params(cfg):,} parameters), more than cernet loads ({MAX_PARAMS:,})"
        )
    if not all(np.isfinite(v) for v in (*cfg.tau, *cfg.alpha)) or any(a < 0 for a in cfg.alpha):
        raise CheckpointError(f"{where}: tau and alpha must be finite (alpha >= 0)")
    classes = meta["classes"]
    if not isinstance(classes, list) or not all(isinstance(c, str) and c for c in classes):
        raise CheckpointError(f"{where}: classes must be a list of non-empty strings")
    if len(set(classes)) != len(classes):
        dup = sorted({c for c in classes if classes.count(c) > 1})
        raise CheckpointError(f"{where}: class names must be unique, {readers.short(dup)} appear more than once")
    steps = meta.get("steps")
    if "steps" in meta and (isinstance(steps, bool) or not isinstance(steps, int) or not 2 <= steps <= MAX_STEPS):
        raise CheckpointError(f"{where}: steps must be a whole number 2..{MAX_STEPS}, got {steps!r}")
    dt = meta.get("dt")
    if "dt" in meta and (isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (np.isfinite(dt) and dt > 0)):
        raise CheckpointError(f"{where}: dt must be a positive number of seconds, got {str(dt)[:40]}")
    return list(classes)


def _expected_shapes(cfg: ModelConfig) -> dict[str, tuple]:
    """Every parameter's shape for ``cfg``, without allocating (the meta device)."""
    with torch.device("meta"):
        net = CERNet(cfg, 1)
    return {name: tuple(p.shape[1:]) for name, p in net.named_parameters()}


def load_checkpoint(path: Path, seed: int | None = None, device: str = "cpu") -> tuple[CERNet, dict]:
    ck = _resolve(Path(path), seed)
    if ck.suffix != ".safetensors":
        raise CheckpointError(f"{ck}: expected a .safetensors checkpoint")
    cfg_path = ck.with_suffix(".json")
    for f in (ck, cfg_path):
        if f.exists() and not f.is_file():
            raise CheckpointError(f"{f}: not a regular file (a FIFO, device or socket)")
    if not cfg_path.exists():
        raise CheckpointError(f"{ck}: its config {cfg_path.name} is missing beside it")
    try:
        meta = readers.read_json(cfg_path, "checkpoint config", kind=None, error=CheckpointError)
    except CheckpointError as e:
        raise CheckpointError(f"not a readable checkpoint config: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(
            f"{cfg_path}: not a cernet checkpoint config (format {meta.get('format') if isinstance(meta, dict) else None!r})"
        )
    try:
        cfg = ModelConfig(**meta["model"])
        Scaler(**meta["scaler"])
        classes = _check_meta(meta, cfg, cfg_path)
    except (KeyError, TypeError, ValueError, OverflowError) as e:
        if isinstance(e, CheckpointError):
            raise
        raise CheckpointError(f"{cfg_path}: incomplete or invalid config ({str(e)[:200]})") from None
    if len(classes) != cfg.n_classes:
        raise CheckpointError(f"{cfg_path}: {len(classes)} class names for a model of {cfg.n_classes} classes")
    expected = _expected_shapes(cfg)
    codes = meta.get("take_code_labels")
    if codes is not None:
        if not isinstance(codes, list) or not all(isinstance(l, str) and l in classes for l in codes):
            raise CheckpointError(f"{cfg_path}: take_code_labels must list class names of this model")
        expected[TAKE_CODES] = (len(codes), cfg.n_classes)
    try:
        readers.check_regular(ck, "checkpoint", CheckpointError)
        with safe_open(str(ck), framework="pt") as f:  # shapes from the header, nothing loaded yet
            got = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
            dtypes = {k: f.get_slice(k).get_dtype() for k in f.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{ck}: corrupt or truncated weights ({e})") from None
    if set(expected) != set(got) or any(expected[k] != got[k] for k in expected):
        diff = sorted(k for k in set(expected) | set(got) if expected.get(k) != got.get(k))
        raise CheckpointError(
            f"{ck}: weights do not match the config {cfg.nodes} "
            f"(mismatched: {', '.join(diff[:4])}{'...' if len(diff) > 4 else ''})"
        )
    ints = sorted(k for k, d in dtypes.items() if not d.startswith(("F", "BF")))
    if ints:
        raise CheckpointError(f"{ck}: weights {', '.join(ints[:4])} are {dtypes[ints[0]]}, not floating point")
    try:
        tensors = load_file(str(ck))
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{ck}: corrupt or truncated weights ({e})") from None
    bad = sorted(k for k, t in tensors.items() if not bool(torch.isfinite(t).all()))
    if bad:
        raise CheckpointError(f"{ck}: weights {', '.join(bad[:4])} hold NaN or infinity; retrain, or use another seed")
    net = CERNet(cfg, 1)
    with torch.no_grad():
        for name, p in net.named_parameters():
            p.copy_(tensors[name].unsqueeze(0))
    meta["path"] = str(ck)
    return net.to(device), meta


def load_take_codes(meta: dict) -> np.ndarray | None:
    """The (N, K) per-take class vectors a checkpoint holds (``load_checkpoint`` checked their
    shape against ``meta["take_code_labels"]``), or None."""
    if meta.get("take_code_labels") is None or "path" not in meta:
        return None
    with safe_open(str(meta["path"]), framework="pt") as f:
        return f.get_tensor(TAKE_CODES).double().numpy()
