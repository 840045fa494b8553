"""A trained model as a user holds it: ``MotorMemory`` (network + scaler + classes) and the
``Stepper`` that advances it one control step at a time (prior, prediction, posterior).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cernet_cli.model.checkpoint import Scaler, load_checkpoint, load_take_codes
from cernet_cli.model.network import CERNet, ModelConfig


@dataclass
class StepOutput:
    """What one closed-loop step of the network gives (metres for x, normalised units for eps)."""

    x: np.ndarray  # (B, 3) the prior prediction of this step
    eps: np.ndarray  # (B, 3) prediction error x - x_obs (zeros in open loop)
    layer_error: np.ndarray  # (B, N) |e^n| per layer, bottom first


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
        self._pending: tuple[list[torch.Tensor], torch.Tensor] | None = None  # (h_p, x) of this step

    def _prior(self) -> tuple[list[torch.Tensor], torch.Tensor]:
        if self._pending is None:
            self._pending = self.net.predict(self.h, self.cd)
        return self._pending

    @torch.no_grad()
    def predict(self) -> np.ndarray:
        return self.mem.scaler.from_norm(self._prior()[1][0].cpu().numpy().astype(np.float64))

    @torch.no_grad()
    def observe(self, obs: np.ndarray | None) -> StepOutput:
        """Advance one step. Returns the prediction, eps (normalised units) and per-layer |e|."""
        x_m = self.predict()
        h_p, x = self._prior()
        self._pending = None
        B, N = x.shape[1], self.net.n_layers
        if obs is None:
            self.h = h_p
            eps = np.zeros((B, 3))
            e = np.zeros((B, N))
        else:
            o = torch.as_tensor(
                self.mem.scaler.to_norm(np.asarray(obs, dtype=np.float64)), dtype=x.dtype, device=x.device
            ).reshape(1, B, -1)
            self.h, eps_t, e_t = self.net.correct(h_p, x, o)
            eps = eps_t[0].cpu().numpy()
            e = torch.stack([en[0].norm(dim=-1) for en in e_t], dim=-1).cpu().numpy()
        self.t += 1
        return StepOutput(x_m, eps, e)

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

    def take_codes(self, labels) -> np.ndarray | None:
        """The class vectors learnt in training for the takes ``labels`` (N, K), when the checkpoint
        holds them for exactly these takes in this order (``train(take_codes=True)``), else None."""
        if list(self.meta.get("take_code_labels") or []) != [str(l) for l in labels]:
            return None
        return load_take_codes(self.meta)

    def to_norm(self, x):
        return self.scaler.to_norm(x)

    def from_norm(self, x):
        return self.scaler.from_norm(x)

    def class_ids(self, labels) -> list[int]:
        unknown = [l for l in labels if l not in self.classes]
        if unknown:
            raise ValueError(
                f"unknown class(es) {', '.join(map(repr, unknown))}; this model knows "
                f"{''.join(self.classes) if all(len(c) == 1 for c in self.classes) else self.classes}"
            )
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
