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

from .constants import SCALE_RANGE
from .dataset import atomic_write
from .model import CERNet, ModelConfig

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


class Stepper:
    """Closed-loop stepping of a batch of B trajectories, in metres.

    Each step: ``x = predict()`` (the prior prediction), the robot moves, then ``observe(obs)``
    with the measured position (posterior update) or ``None`` (open loop: h_q = h_p).
    """

    def __init__(self, mem: "MotorMemory", C: torch.Tensor):
        self.mem, self.net = mem, mem.net
        self.C = C
        self.cd = self.net.class_drive(C.unsqueeze(0))
        self.h = self.net.zero_state(C.shape[0])
        self.t = 0
        self._pending = None

    @torch.no_grad()
    def predict(self) -> np.ndarray:
        if self._pending is None:
            self._pending = self.net.predict(self.h, self.cd)
        return self.mem.scaler.from_norm(self._pending[1][0].cpu().numpy().astype(np.float64))

    @torch.no_grad()
    def observe(self, obs: np.ndarray | None) -> dict:
        """Advance one step. Returns the prediction, eps (normalised units) and per-layer |e|."""
        x_m = self.predict()
        h_p, x = self._pending
        self._pending = None
        B, N = x.shape[1], self.net.n_layers
        if obs is None:
            self.h = h_p
            eps = np.zeros((B, 3))
            e = np.zeros((B, N))
        else:
            o = torch.as_tensor(self.mem.scaler.to_norm(np.asarray(obs, dtype=np.float64)),
                                dtype=x.dtype, device=x.device).reshape(1, B, -1)
            self.h, eps_t, e_t = self.net.correct(h_p, x, o)
            eps = eps_t[0].cpu().numpy()
            e = torch.stack([en[0].norm(dim=-1) for en in e_t], dim=-1).cpu().numpy()
        self.t += 1
        return {"x": x_m, "eps": eps, "layer_error": e}

    @torch.no_grad()
    def future(self, steps: int) -> np.ndarray:
        """The next ``steps`` predictions (B, steps, 3) metres under C, open loop from the current
        state: what the network expects to happen if nothing corrects it."""
        pred, _, _ = self.net(self.C.unsqueeze(0), steps=steps, h0=self.h)
        return self.mem.scaler.from_norm(pred[0].cpu().numpy().astype(np.float64))


class MotorMemory:
    """A trained network with its data scaling and class names: what the commands use."""

    def __init__(self, net: CERNet, meta: dict):
        self.net, self.meta = net.eval(), meta
        self.config: ModelConfig = net.cfg
        self.classes: list[str] = list(meta["classes"])
        self.scaler = Scaler(**meta["scaler"])
        self.dt = float(meta.get("dt", 0.05))
        self.steps = int(meta.get("steps", 100))

    @property
    def device(self):
        return self.net.W_o.device

    def to_norm(self, x):
        return self.scaler.to_norm(x)

    def from_norm(self, x):
        return self.scaler.from_norm(x)

    def class_ids(self, labels) -> list[int]:
        unknown = [l for l in labels if l not in self.classes]
        if unknown:
            raise ValueError(f"unknown class(es) {', '.join(map(repr, unknown))}; this model knows "
                             f"{''.join(self.classes) if all(len(c) == 1 for c in self.classes) else self.classes}")
        return [self.classes.index(l) for l in labels]

    def one_hot(self, labels) -> torch.Tensor:
        ids = torch.tensor(self.class_ids(labels), device=self.device)
        return torch.nn.functional.one_hot(ids, len(self.classes)).to(self.net.W_o.dtype)

    def start(self, labels, C: torch.Tensor | None = None) -> Stepper:
        return Stepper(self, self.one_hot(labels) if C is None else C.to(self.device, self.net.W_o.dtype))

    @torch.no_grad()
    def open_loop(self, labels, steps: int | None = None) -> np.ndarray:
        """Predictions with no observation (h_q = h_p), metres, (B, T, 3)."""
        pred, _, _ = self.net(self.one_hot(labels).unsqueeze(0), steps=steps or self.steps)
        return self.scaler.from_norm(pred[0].cpu().numpy().astype(np.float64))


def load_model(path, seed: int | None = None, device: str = "cpu") -> MotorMemory:
    """A run folder (its lowest-loss seed unless ``seed``) or a .safetensors checkpoint."""
    net, meta = load_checkpoint(Path(path), seed, device)
    return MotorMemory(net, meta)
