"""What the two simulated Reachy arms (``sim``: kinematic, ``mujoco``: a body) do the same way.

A subclass sets ``self.arm`` in ``connect()`` to an arm with ``tip_position``, ``set_compliant``,
``compliant``, ``teleport``/``home_q``, ``kin.ik``/``q_goal``, ``set_joint_goals``, ``apply_push``,
``step(dt)``, ``joint_names``/``q``; and ``self.demo``/``self._t``/``self.n_ticks`` in ``__init__``
(``self._demo_count`` 0 in ``connect()``).  Its ``config_type`` has the fields ``max_joint_step``,
``ik_iters``, ``realtime``, ``seed`` (``seed_option()``: unset, drawn fresh) and ``variation`` (the
simulated person's, ``sim_world.Demonstrator``).
"""

from __future__ import annotations

import secrets
from typing import Any

import numpy as np

from cernet_cli.robot.backend import SEED_MAX, Backend, BackendError, option

from .kinematics import IKError
from .sim_world import Demonstrator


def seed_option() -> Any:
    """The config field of the simulated person's and the sensor noise's seed.  Unset, each backend
    object draws a fresh one (``fresh_seed``): a new recording gets new takes, and the seed drawn is
    in ``config`` and ``opts``, so the recording (its metadata) and the --json summary say it and
    ``-o seed=S`` repeats the session."""
    return option(
        None,
        f"seed of the sensor noise and the simulated person, 0..{SEED_MAX} (unset: drawn fresh each "
        "session, so a new recording gets new takes; the recording keeps it)",
        min=0,
        max=SEED_MAX,
        integer=True,
    )


def fresh_seed() -> int:
    """A seed no earlier session chose: from the operating system's randomness, 0..SEED_MAX."""
    return secrets.randbelow(SEED_MAX + 1)


class SimulatedArmBackend(Backend):
    """The backend methods shared by the simulated arms: sensing, acting, compliance, ticks."""

    def __init__(self, **opts):
        if opts.get("seed") is None:  # unset: this session's own
            opts["seed"] = fresh_seed()
        super().__init__(**opts)

    def _need(self):
        if self.arm is None:
            raise BackendError(f"{self.name} backend is not connected (use it as `with backend:` or call connect())")
        return self.arm

    def close(self) -> None:
        if self.arm is not None:
            self.arm.set_compliant(False)  # a simulated arm is "safe" when holding
        self.demo = None

    def home(self) -> None:
        arm = self._need()
        arm.set_compliant(False)
        arm.teleport(arm.home_q)

    # --- sensing and acting ------------------------------------------------------------------
    def observe(self) -> np.ndarray:
        return self._need().tip_position()

    def command(self, target) -> None:
        arm = self._need()
        if arm.compliant:
            raise BackendError("the arm is compliant; stiffen it (set_compliant(False)) before commanding it")
        try:
            q = arm.kin.ik(arm.q_goal, target, max_joint_step=self.config.max_joint_step, iters=self.config.ik_iters)
        except IKError as e:
            raise e.at(f"at control step {self.n_ticks}") from None
        arm.set_joint_goals(q)

    def set_compliant(self, on: bool) -> None:
        self._need().set_compliant(on)
        if not on:
            self.demo = None

    def push(self, offset) -> None:
        self._need().apply_push(offset)

    def tick(self) -> None:
        arm = self._need()
        if self.demo is not None and arm.compliant:
            self.demo.drive(arm, self._t)
        self._t += 1
        try:
            arm.step(self.features.control_period)  # a hand or a push moves the joints through IK
        except IKError as e:
            raise e.at(f"at control step {self.n_ticks}") from None
        self.n_ticks += 1
        if self.config.realtime:
            super().tick()

    # --- the simulated person ----------------------------------------------------------------
    def start_demonstration(self, trajectory, variation=None, seed=None, take=None):
        """Make the arm compliant and have the simulated person bring it to the trajectory's start;
        each later ``tick()`` their hand moves it one step along the (varied) trajectory.  Take k
        of a session is varied by seed ``seed option * 100003 + k``; ``take`` (its index in the
        recording) moves k on past the takes already on disk when a session resumes a file (a
        fresh recording: the same k)."""
        arm = self._need()
        if take is not None:
            self._demo_count = max(self._demo_count, int(take))
        if seed is None:
            seed = self.config.seed * 100_003 + self._demo_count
        self._demo_count += 1
        self.demo = Demonstrator(trajectory, self.config.variation if variation is None else variation, seed)
        self.demo.start(arm)
        self._t = 0
        return self.demo

    def joint_positions(self) -> dict[str, float]:
        arm = self._need()
        return dict(zip(arm.joint_names, map(float, arm.q)))
