"""The Reachy 2021 left arm as a body in MuJoCo: servos, gravity, a table, a hand and pushes.

``PhysicsArm`` has the same surface as ``sim_world.SimArm`` (``q``, ``q_goal``, ``set_joint_goals``,
``set_compliant``, ``tip_position``, ``move_hand``, ``apply_push``, ``teleport``, ``step``), so
the simulated person of ``sim_world.py`` moves it unchanged; its settings are the ``mujoco``
backend's options (``config.py``: ``MujocoConfig``).  Each ``step(dt)`` integrates
``dt / timestep`` MuJoCo steps with the servos as MuJoCo actuators (``model.build``): each aims
at the goal it received ``latency`` control ticks ago, less its dead band (evaluated once per
tick); compliant = torque off (the servos' actuator group disabled).

* the hand (compliant mode, ``move_hand``): a person holding the tip, a mocap body joined to the
  tip by a soft ``connect`` constraint (time constant ``hand_timeconst`` s, critically damped),
  moved in 5 even steps within the tick to the hand's next point; it carries the arm's weight;
* a push (``apply_push(offset)``, during the next step): the force at the tip that would move the
  held arm's tip statically by ``offset`` metres against the servos' stiffness,
  F = (J K⁻¹ Jᵀ)⁻¹ offset (J the tip's position Jacobian, K the servos' stiffness), applied
  through ``MjData.xfrc_applied`` on the tip body; ``last_force`` keeps it (N, torso frame);
* the measured tip is the tip site of the simulated state (+ Gaussian sensor ``noise``, m).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..kinematics import ArmKinematics
from ..reachy2021 import TIP_FRAME, URDF
from ..sim_world import home_q
from .config import MujocoConfig
from .model import build, urdf_for_physics
from .servos import ServoBank, servos_for


def _import_mujoco():
    import mujoco

    return mujoco


class PhysicsArm:
    HAND_TIMECONST = 0.03  # s, the hand's soft constraint
    STIFFNESS_SCALE = 1.0  # on the servos' datasheet stiffness
    SETTLE = 0.5  # s the stiff arm settles under its weight after a teleport

    def __init__(self, config: MujocoConfig | None = None):
        c = self.config = config or MujocoConfig()
        urdf, tip_frame, table_z, timestep = c.urdf or URDF, TIP_FRAME, c.table_z, c.timestep
        friction, hand_timeconst, stiffness_scale = c.friction, self.HAND_TIMECONST, self.STIFFNESS_SCALE
        self._mj = _import_mujoco()
        urdf_for_physics(urdf)  # a URDF that cannot be read: one clear error, first
        self.kin = ArmKinematics(urdf, tip_frame)
        self.servos = ServoBank(servos_for(self.kin.joint_names), stiffness_scale)
        self.model, self.ids = build(
            urdf, tip_frame, self.kin.joint_names, self.servos, table_z, timestep, friction, hand_timeconst
        )
        if not c.gravity:
            self.model.opt.gravity[:] = 0.0
        self.data = self._mj.MjData(self.model)
        self.timestep, self.noise, self.latency = float(timestep), float(c.noise), int(c.latency)
        self.settle_time = float(self.SETTLE)
        self.rng = np.random.default_rng(c.seed)
        self.home_q = home_q(self.kin)
        self.compliant = False
        self._hand: np.ndarray | None = None
        self._hand_prev: np.ndarray | None = None
        self._push: np.ndarray | None = None
        self.last_force = np.zeros(3)
        self.time = 0.0
        self._jac = np.zeros((3, self.model.nv))
        self.teleport(self.home_q)

    @property
    def joint_names(self) -> list[str]:
        return self.kin.joint_names

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self.ids["qpos"]].copy()

    @property
    def qdot(self) -> np.ndarray:
        return self.data.qvel[self.ids["dof"]].copy()

    # --- what a controller sees ---------------------------------------------------------------
    def set_joint_goals(self, q_goal) -> None:
        self.q_goal = self.kin.clip(np.asarray(q_goal, dtype=float))

    def set_compliant(self, on: bool) -> None:
        self.compliant = bool(on)
        if not on:  # torque on where it is: hold, do not jump
            self._hand = self._hand_prev = None
            self.q_goal = self.q
            self._reset_latency(self.q_goal)

    def tip_position(self) -> np.ndarray:
        x = self.true_tip_position()
        if self.noise > 0:
            x = x + self.rng.normal(0.0, self.noise, 3)
        return x

    def true_tip_position(self) -> np.ndarray:
        return self.data.site_xpos[self.ids["tip_site"]].copy()

    def contact_force(self) -> float:
        """Normal force (N) of the pen on the table now (0 when it does not touch)."""
        mj, f = self._mj, np.zeros(6)
        total = 0.0
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            if {c.geom1, c.geom2} == {self.ids["pen"], self.ids["table"]}:
                mj.mj_contactForce(self.model, self.data, i, f)
                total += abs(f[0])
        return total

    # --- the outside world --------------------------------------------------------------------
    def move_hand(self, xyz) -> None:
        """A hand takes the (compliant) tip towards ``xyz`` during the next step."""
        self._hand = np.asarray(xyz, dtype=float).reshape(3)

    def release_hand(self) -> None:
        self._hand = self._hand_prev = None

    def apply_push(self, offset) -> None:
        """A force that would hold the tip displaced by ``offset`` (m) acts during the next step."""
        self._push = np.asarray(offset, dtype=float).reshape(3)

    def teleport(self, q) -> None:
        """Put the joints at ``q`` at rest (resets, tests), then let the servos take the arm's
        weight for ``SETTLE`` s (it sags to where they hold it)."""
        mj, d = self._mj, self.data
        q = self.kin.clip(np.asarray(q, dtype=float))
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        d.qpos[self.ids["qpos"]] = q
        d.xfrc_applied[:] = 0.0
        mj.mj_forward(self.model, d)
        self.q_goal = q.copy()
        self._reset_latency(q)
        if not self.compliant and self.settle_time > 0:
            self._integrate(int(round(self.settle_time / self.timestep)))

    def _reset_latency(self, q) -> None:
        self._applied = np.asarray(q, float).copy()
        self._queue: deque = deque()

    # --- time ---------------------------------------------------------------------------------
    def _tip_jacobian(self) -> np.ndarray:
        self._mj.mj_jacSite(self.model, self.data, self._jac, None, self.ids["tip_site"])
        return self._jac[:, self.ids["dof"]]

    def push_force(self, offset) -> np.ndarray:
        """The tip force (N) that moves the held tip statically by ``offset`` (m), this pose."""
        J = self._tip_jacobian()
        C = J @ np.diag(1.0 / self.servos.stiffness) @ J.T
        return np.linalg.solve(C + 1e-9 * np.eye(3), np.asarray(offset, float))

    def _apply_tip_force(self, F: np.ndarray) -> None:
        b, d = self.ids["tip_body"], self.data
        r = self.true_tip_position() - d.xipos[b]
        d.xfrc_applied[b, :3] = F
        d.xfrc_applied[b, 3:] = np.cross(r, F)

    def _servo_goal(self) -> np.ndarray:
        """What the proportional actuators aim at this tick: the goal less the dead band."""
        q = self.q
        e = self._applied - q
        return q + np.sign(e) * np.maximum(np.abs(e) - self.servos.band, 0.0)

    def _integrate(self, n: int, hand_from: np.ndarray | None = None, hand_to: np.ndarray | None = None) -> None:
        mj, m, d = self._mj, self.model, self.data
        m.opt.disableactuator = 2 if self.compliant else 0  # group 1 = the servos: torque off
        d.ctrl[self.ids["ctrl_p"]] = self._servo_goal()
        d.ctrl[self.ids["ctrl_emf"]] = 1.0
        d.eq_active[self.ids["grip"]] = hand_to is not None
        if hand_to is None:
            mj.mj_step(m, d, n)
            return
        chunks = min(n, 5)  # the hand moves smoothly within the tick
        done = 0
        for c in range(1, chunks + 1):
            d.mocap_pos[self.ids["hand"]] = hand_from + (hand_to - hand_from) * (c / chunks)
            k = n * c // chunks - done
            mj.mj_step(m, d, k)
            done += k

    def step(self, dt: float) -> None:
        mj = self._mj
        if dt <= 0:  # the person places the arm (a countdown): no time passes
            if self.compliant and self._hand is not None:
                q = self.kin.ik(self.q, self._hand, iters=3)
                self.data.qpos[self.ids["qpos"]] = q
                self.data.qvel[:] = 0.0
                mj.mj_forward(self.model, self.data)
                self._hand_prev = self.true_tip_position()
            return
        self._queue.append(self.q_goal.copy())
        while len(self._queue) > self.latency:
            self._applied = self._queue.popleft()
        n = max(1, int(round(dt / self.timestep)))
        hand_from = hand_to = None
        if self.compliant and self._hand is not None:
            hand_from = self.true_tip_position() if self._hand_prev is None else self._hand_prev
            hand_to = self._hand
            self._hand_prev = self._hand.copy()
        self.last_force = np.zeros(3)
        if self._push is not None:
            self.last_force = self.push_force(self._push)
            self._apply_tip_force(self.last_force)
            self._push = None
        self._integrate(n, hand_from, hand_to)
        self.data.xfrc_applied[:] = 0.0
        if self.compliant:
            self.q_goal = self.q
        self.time += dt
