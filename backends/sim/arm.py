"""The simulated Reachy 2021 left arm at joint level: servo tracking, compliance, a hand, pushes.

``SimArm`` is a kinematic simulator (no dynamics): each ``step(dt)``

* stiff arm: every joint tracks its goal as a first-order lag (time constant ``lag`` s) with a
  velocity limit (``max_velocity`` rad/s), then the joint limits;
* compliant arm: the goals are ignored and the arm goes where an external hand takes it
  (``move_hand(xyz)``: the tip is dragged there through IK from the present joints, as a person
  holding the gripper does); the goals follow the present position, so stiffening holds it;
* an external push (``apply_push(offset)``) holds the tip displaced by ``offset`` during that step
  (joints moved through IK); once released, the displacement relaxes with the servo lag.

The measured tip position is the forward kinematics of the simulated joints plus optional
Gaussian sensor noise (``noise`` m); it never comes from a command.  The Reachy gRPC simulator
wraps this class too.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..kinematics import ArmKinematics, IKError
from ..reachy2021 import HOME_POSE_LEFT, JOINTS, TIP_FRAME, URDF  # noqa: F401 (JOINTS re-exported)

# tip position of the authors' home pose (reachy2021.HOME_POSE_LEFT), torso frame
HOME_TIP = HOME_POSE_LEFT[:3, 3].copy()
ELBOW_90 = np.array([0.0, 0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0])


@lru_cache(maxsize=None)
def _home_q(urdf: str, tip: str) -> tuple[float, ...]:
    kin = ArmKinematics(urdf, tip)
    q = ELBOW_90[: kin.n].copy() if kin.n == len(ELBOW_90) else np.zeros(kin.n)
    try:
        for _ in range(100):
            q = kin.ik(q, HOME_TIP)
    except IKError as e:
        raise e.at("while finding the home pose") from None
    return tuple(q)


class SimArm:
    def __init__(
        self,
        urdf: str | Path = URDF,
        tip_frame: str = TIP_FRAME,
        lag: float = 0.05,
        max_velocity: float = 3.0,
        noise: float = 0.0,
        seed: int | None = None,
        hand_iters: int = 3,
        kinematics: ArmKinematics | None = None,
        q0=None,
    ):
        self.kin = kinematics or ArmKinematics(urdf, tip_frame)
        self.lag, self.max_velocity, self.noise = float(lag), float(max_velocity), float(noise)
        self.hand_iters = int(hand_iters)
        self.rng = np.random.default_rng(seed)
        self.home_q = np.array(_home_q(str(self.kin.urdf_path), self.kin.tip_frame))
        self._q_servo = self.kin.clip(self.home_q if q0 is None else np.asarray(q0, float))
        self.q_goal = self._q_servo.copy()
        self.q = self._q_servo.copy()  # present joint positions (rad)
        self.compliant = False
        self._hand: np.ndarray | None = None
        self._push: np.ndarray | None = None
        self._disp = np.zeros(3)  # tip displacement held by an external force
        self.time = 0.0

    @property
    def joint_names(self) -> list[str]:
        return self.kin.joint_names

    # --- what a controller sees ---------------------------------------------------------------
    def set_joint_goals(self, q_goal) -> None:
        self.q_goal = self.kin.clip(np.asarray(q_goal, dtype=float))

    def set_compliant(self, on: bool) -> None:
        self.compliant = bool(on)
        if not on:  # stiffen where it is: hold, do not jump
            self._hand = None
            self.q_goal = self.q.copy()

    def tip_position(self) -> np.ndarray:
        x = self.kin.fk(self.q)
        if self.noise > 0:
            x = x + self.rng.normal(0.0, self.noise, 3)
        return x

    def true_tip_position(self) -> np.ndarray:
        return self.kin.fk(self.q)

    # --- the outside world --------------------------------------------------------------------
    def move_hand(self, xyz) -> None:
        """A hand takes the (compliant) tip towards ``xyz`` during the next step."""
        self._hand = np.asarray(xyz, dtype=float).reshape(3)

    def release_hand(self) -> None:
        self._hand = None

    def apply_push(self, offset) -> None:
        """An external force holds the tip displaced by ``offset`` (m) during the next step."""
        self._push = np.asarray(offset, dtype=float).reshape(3)

    def teleport(self, q) -> None:
        """Put the joints at ``q`` at once (resets, tests)."""
        self._q_servo = self.kin.clip(np.asarray(q, dtype=float))
        self.q = self._q_servo.copy()
        self.q_goal = self.q.copy()
        self._disp[:] = 0.0

    # --- time ---------------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        kin = self.kin
        if self.compliant:
            if self._hand is not None:
                self._q_servo = kin.ik(self.q, self._hand, iters=self.hand_iters)
            else:
                self._q_servo = self.q.copy()
            self.q_goal = self._q_servo.copy()
        else:
            a = 1.0 if self.lag <= 0 else 1.0 - math.exp(-dt / self.lag)
            dq = a * (self.q_goal - self._q_servo)
            vmax = self.max_velocity * dt
            self._q_servo = kin.clip(self._q_servo + np.clip(dq, -vmax, vmax))
        # an external force: held while applied, relaxes with the servo lag once released
        if self._push is not None:
            self._disp = self._push
            self._push = None
        elif self._disp.any():
            self._disp = self._disp * (0.0 if self.lag <= 0 else math.exp(-dt / self.lag))
            if np.abs(self._disp).max() < 1e-6:
                self._disp = np.zeros(3)
        if self._disp.any():
            x = kin.fk(self._q_servo) + self._disp
            self.q = kin.ik(self._q_servo, x, iters=3)
        else:
            self.q = self._q_servo.copy()
        self.time += dt
