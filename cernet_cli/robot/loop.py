"""The control loop every backend goes through: safety bounds, pacing, and a safe stop.

* ``SafetyLimits``: every commanded tip target is clipped to the workspace box and to at most
  ``max_step`` metres from the previous command (from the measured position for the first
  command after ``home()``/``rebase()``, and whenever the arm is measured more than
  2 x ``max_step`` away from that command), so the command stream never jumps, and an arm
  pushed a little by hand is not dragged along by its own bound.
  Clipped targets are counted and reported; an out-of-bounds target is never sent.
* Pacing: one ``backend.tick()`` per step: real time on robots (drift-free sleep at the control
  period), instant in a simulator unless ``realtime`` is asked for.
* The measured tip is watched too: while the loop drives the arm (from its first ``move`` after
  ``home()``/``rebase()``), a measured tip further out of the box than ``box_tolerance`` (beyond
  where it was when the loop took over) stops the run with :class:`SafetyStop`: the targets are
  bounded, but an IK, a joint map or a calibration can still take the real tip elsewhere.
* Safety: ``session(backend)`` connects and always closes (on errors, Ctrl-C, SIGTERM and SIGHUP
  too, see ``cernet_cli.signals``; a second signal cannot cut the close short); ``run`` turns a
  Ctrl-C into a clean stop that keeps the steps done so far.
* ``play_through(backend, trajectories)``: fixed trajectories played the same way (no model), the
  measured paths returned.

    with session(make_backend("sim")) as backend:
        loop = ControlLoop(backend)
        def step(t):
            x = loop.observe()
            loop.move(target_for(t, x))
        result = loop.run(100, step)
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable

import numpy as np

from cernet_cli.robot.backend import Backend, BackendError, Pacer
from cernet_cli.robot.safety import ClipStats, SafetyLimits


class SafetyStop(BackendError):
    """The measured tip left the workspace box: the run stopped and the arm was made safe."""


@dataclass
class LoopResult:
    steps: int  # steps completed
    interrupted: bool = False  # stopped by Ctrl-C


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
        self._pacer = Pacer(self.period)  # a simulator paced at the control period (--realtime)
        self.tolerance = float(getattr(backend.features, "box_tolerance", 0.10))
        self._driving = False  # the loop has commanded the arm since the last rebase
        self._out0 = 0.0  # how far out of the box the tip was when it took over

    def observe(self) -> np.ndarray:
        x = np.asarray(self.backend.observe(), dtype=float).reshape(3)
        if not np.all(np.isfinite(x)):
            raise BackendError(f"backend {self.backend.name!r} measured a non-finite position {x}")
        self.last_obs = x
        if self._driving:
            far = self.limits.outside(x)
            if far > self._out0 + self.tolerance:
                raise SafetyStop(
                    f"the measured tip {np.round(x, 3).tolist()} m left the workspace box "
                    f"{self.limits.box_text()} m "
                    f"by {far:.3f} m (tolerance {self.tolerance:g} m); stopped, the arm is made safe"
                )
        return x

    def bound(self, target) -> np.ndarray:
        """The target the backend will actually get (counted when clipped)."""
        obs = self.last_obs if self.last_obs is not None else self.observe()
        last = self.last_cmd
        if last is None or np.linalg.norm(obs - last) > 2 * self.limits.max_step:
            last = obs  # the arm is elsewhere (homed, moved by hand)
        out, reasons = self.limits.bound(target, last)
        if not self._driving:
            self._driving, self._out0 = True, self.limits.outside(obs)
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
        self._driving = False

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
            self._pacer.wait()

    @contextmanager
    def handed_over(self, person_draws=None, countdown=None, why: str = "record", take: int | None = None):
        """The arm handed to a person for the with-block: home, then compliant (or, on a backend
        with a built-in demonstrator and a ``person_draws`` (T, 3), the simulated person takes it:
        ``take`` as ``Backend.start_demonstration``), the clock restarted; stiffened again on
        leaving, on errors and Ctrl-C too."""
        b = self.backend
        if not b.features.can_compliant:
            raise BackendError(f"backend {b.name!r} cannot be made compliant, so it cannot {why}")
        b.home()
        if person_draws is not None and b.features.can_demonstrate:
            b.start_demonstration(person_draws, take=take)  # compliant + the simulated person at the start
        else:
            b.set_compliant(True)
        if countdown is not None:
            countdown()
        self.reset_clock()
        try:
            yield self
        finally:
            b.set_compliant(False)  # stiffen: hold where the hand left it

    def reset_clock(self) -> None:
        self._pacer.reset()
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
        from cernet_cli.signals import deferred

        with deferred(raise_after=False):  # a second Ctrl-C/SIGTERM must not cut the safe stop short
            try:
                backend.close()
            except Exception as e:  # never hide the original error behind a close failure
                import sys

                print(f"warning: closing backend {backend.name!r} failed: {e}", file=sys.stderr)


def play_through(backend, trajectories: np.ndarray, approach_steps: int = 20, limits=None) -> np.ndarray:
    """Play fixed trajectories (K, T, 3) on a connected backend; returns the measured paths.

    The same motion as ``experiments.generate.generate`` without the model: home, approach the
    first point, then one bounded command per control tick.  The evaluation plays its DMP peer so
    (``experiments/tables.py``); ``bench/sim_floor.py`` the training letters themselves.
    """
    loop = ControlLoop(backend, limits)
    out = np.empty_like(np.asarray(trajectories, dtype=float))
    for k, traj in enumerate(trajectories):
        backend.home()
        if backend.features.can_compliant:
            backend.set_compliant(False)
        loop.observe()
        for _ in range(approach_steps):
            if np.linalg.norm(loop.last_obs - traj[0]) < 1e-3:
                break
            loop.move(traj[0])
            loop.observe()
        for t, x in enumerate(traj):
            loop.move(x)
            out[k, t] = loop.observe()
    return out
