"""Safety limits of every commanded target: the workspace box and the largest step per tick.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cernet_cli.robot.backend import BackendError, Features


@dataclass
class SafetyLimits:
    workspace_min: np.ndarray | Sequence[float]     # stored as a (3,) array
    workspace_max: np.ndarray | Sequence[float]
    max_step: float

    def __post_init__(self):
        self.workspace_min = np.asarray(self.workspace_min, dtype=float).reshape(3)
        self.workspace_max = np.asarray(self.workspace_max, dtype=float).reshape(3)
        self.max_step = float(self.max_step)
        if np.any(self.workspace_min >= self.workspace_max):
            raise ValueError(f"workspace box is empty: min {self.workspace_min} >= max {self.workspace_max}")
        if not self.max_step > 0:
            raise ValueError(f"max_step must be > 0 m, got {self.max_step}")

    @classmethod
    def from_features(cls, features: Features, workspace_min=None, workspace_max=None,
                      max_step: float | None = None) -> "SafetyLimits":
        lo, hi = features.workspace
        return cls(lo if workspace_min is None else workspace_min,
                   hi if workspace_max is None else workspace_max,
                   features.max_step if max_step is None else max_step)

    def contains(self, x) -> bool:
        x = np.asarray(x, dtype=float)
        return bool(np.all(x >= self.workspace_min) and np.all(x <= self.workspace_max))

    def bound(self, target, last=None) -> tuple[np.ndarray, list[str]]:
        """``target`` limited to ``max_step`` from ``last`` and to the box; and why it was clipped."""
        target = np.asarray(target, dtype=float).reshape(3)
        reasons = []
        if not np.all(np.isfinite(target)):
            raise BackendError(f"commanded target is not finite: {target}")
        out = target
        if last is not None:
            last = np.asarray(last, dtype=float).reshape(3)
            d = out - last
            n = float(np.linalg.norm(d))
            if n > self.max_step:
                out = last + d * (self.max_step / n)
                reasons.append("step")
        clipped = np.clip(out, self.workspace_min, self.workspace_max)
        if np.any(clipped != out):
            reasons.append("workspace")
            out = clipped
        return out, reasons

    def to_dict(self) -> dict:
        return {"workspace_min": np.asarray(self.workspace_min).tolist(), "workspace_max": np.asarray(self.workspace_max).tolist(),
                "max_step": self.max_step}


@dataclass
class ClipStats:
    commands: int = 0
    clipped: int = 0
    by_step: int = 0
    by_workspace: int = 0
    steps: list[int] = field(default_factory=list)   # loop steps whose target was clipped

    def to_dict(self) -> dict:
        return {"commands": self.commands, "clipped": self.clipped, "clipped_by_step": self.by_step,
                "clipped_by_workspace": self.by_workspace, "clipped_steps": self.steps[:100]}
