"""The control loop every backend goes through: safety bounds, pacing, and a safe stop.

* ``SafetyLimits``: every commanded tip target is clipped to the workspace box and to at most
  ``max_step`` metres from the previous command (from the measured position for the first
  command after ``home()``/``rebase()``, and whenever the arm is measured more than
  2 x ``max_step`` away from that command), so the command stream never jumps, and an arm
  pushed a little by hand is not dragged along by its own bound.
  Clipped targets are counted and reported; an out-of-bounds target is never sent.
* Pacing: one ``backend.tick()`` per step: real time on robots (drift-free sleep at the control
  period), instant in a simulator unless ``realtime`` is asked for.
* Safety: ``session(backend)`` connects and always closes (on errors and Ctrl-C too); ``run``
  turns a Ctrl-C into a clean stop that keeps the steps done so far.

    with session(make_backend("sim")) as backend:
        loop = ControlLoop(backend)
        def step(t):
            x = loop.observe()
            loop.move(target_for(t, x))
        result = loop.run(100, step)
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .backend import Backend, BackendError, Features


@dataclass
class SafetyLimits:
    workspace_min: np.ndarray
    workspace_max: np.ndarray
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
        return {"workspace_min": self.workspace_min.tolist(), "workspace_max": self.workspace_max.tolist(),
                "max_step": self.max_step}


@dataclass
class LoopResult:
    steps: int                      # steps completed
    interrupted: bool = False       # stopped by Ctrl-C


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


class ControlLoop:
    """Bounded commands and paced ticks on a connected backend."""

    def __init__(self, backend: Backend, limits: SafetyLimits | None = None, realtime: bool = False):
        self.backend = backend
        self.limits = limits or SafetyLimits.from_features(backend.features)
        self.simulated = backend.features.simulated
        self.realtime = bool(realtime)
        self.period = backend.features.control_period
        self.stats = ClipStats()
        self.t = 0
        self.last_obs: np.ndarray | None = None
        self.last_cmd: np.ndarray | None = None
        self._next: float | None = None

    def observe(self) -> np.ndarray:
        x = np.asarray(self.backend.observe(), dtype=float).reshape(3)
        if not np.all(np.isfinite(x)):
            raise BackendError(f"backend {self.backend.name!r} measured a non-finite position {x}")
        self.last_obs = x
        return x

    def bound(self, target) -> np.ndarray:
        """The target the backend will actually get (counted when clipped)."""
        obs = self.last_obs if self.last_obs is not None else self.observe()
        last = self.last_cmd
        if last is None or np.linalg.norm(obs - last) > 2 * self.limits.max_step:
            last = obs                            # the arm is elsewhere (homed, moved by hand)
        out, reasons = self.limits.bound(target, last)
        self.last_cmd = out
        self.stats.commands += 1
        if reasons:
            self.stats.clipped += 1
            self.stats.by_step += "step" in reasons
            self.stats.by_workspace += "workspace" in reasons
            self.stats.steps.append(self.t)
        return out

    def home(self) -> None:
        """Send the backend home and bound the next command from where it then is."""
        self.backend.home()
        self.rebase()

    def rebase(self) -> None:
        """Bound the next command from the measured position (after a move the loop did not make)."""
        self.last_cmd = None
        self.last_obs = None

    def move(self, target) -> np.ndarray:
        """Send the bounded target, then let one control period pass.  Returns what was sent."""
        out = self.bound(target)
        self.backend.command(out)
        self.tick()
        return out

    def tick(self) -> None:
        self.backend.tick()
        self.t += 1
        if self.simulated and self.realtime:
            self._pace()

    def _pace(self) -> None:
        now = time.perf_counter()
        if self._next is None:
            self._next = now
        self._next += self.period
        if self._next > now:
            time.sleep(self._next - now)
        else:
            self._next = now

    def reset_clock(self) -> None:
        self._next = None
        self.backend.reset_clock()

    def run(self, steps: int, step_fn: Callable[[int], None], progress: Callable[[int], None] | None = None) -> LoopResult:
        """Call ``step_fn(t)`` for t = 0..steps-1; Ctrl-C stops cleanly (the caller keeps its data)."""
        self.reset_clock()
        done = 0
        try:
            for t in range(steps):
                step_fn(t)
                done = t + 1
                if progress is not None:
                    progress(done)
        except KeyboardInterrupt:
            return LoopResult(done, interrupted=True)
        return LoopResult(done)


@contextmanager
def session(backend: Backend):
    """Connect ``backend`` and always close it (errors, Ctrl-C): the arm is left safe."""
    try:
        backend.connect()
        yield backend
    finally:
        try:
            backend.close()
        except Exception as e:   # never hide the original error behind a close failure
            import sys
            print(f"warning: closing backend {backend.name!r} failed: {e}", file=sys.stderr)


def open_backend(name: str, options: dict | None = None) -> Backend:
    """A backend by name with options (not connected); errors name the fix."""
    from .backend import make_backend
    return make_backend(name, options)
