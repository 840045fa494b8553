"""Arm kinematics from a URDF: forward kinematics (Pinocchio) and tip-position IK (PlaCo).

One ``ArmKinematics`` serves every arm the project drives: the simulated Reachy 2021 left arm,
the Reachy backend's FK/IK service and URDF-described Dynamixel arms.  Positions are metres in
the arm's base frame (``base_frame``, by default the URDF's root link), angles radians.

PlaCo wraps the URDF with a floating base; it is masked here, as are every joint outside the
arm's chain, so only ``joint_names`` move.  Joint limits are enforced by the QP; URDF velocity
limits are *not* (the official Reachy 2021 URDF gives 0 for every joint, which would freeze the
arm).  A bounded step per call is ``max_joint_step`` instead.  One PlaCo
``solve()`` is one QP step (a few microseconds), so ``ik`` calls it ``iters`` times.

    kin = ArmKinematics("reachy2021_left_arm.urdf", "left_tip")
    x = kin.fk(np.zeros(7))                           # (0, 0.202, -0.6475)
    q = kin.ik(q, x + [0.01, 0, 0], max_joint_step=0.05)
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cernet_cli.robot.backend import BackendError


def _import_placo():
    try:
        import pinocchio
        import placo  # noqa: F401  (needs pinocchio's shared libraries, loaded with it)
    except ImportError as e:  # a placo wheel built against another boost than pin's
        raise BackendError(
            f"PlaCo/Pinocchio cannot be imported ({e}); "
            "install matching versions, e.g. pip install 'placo==0.10.2' (pins pin 3.8.0)"
        ) from None
    return placo, pinocchio


class IKError(BackendError):
    """PlaCo's IK found no step (an infeasible QP, a model it cannot linearise): one line naming the
    arm's model; ``at(where)`` adds when it happened (the control step, the home pose)."""

    def __init__(self, model: str, why: str, where: str = ""):
        self.model, self.why, self.where = model, why, where
        super().__init__(f"the IK of the arm model {model} failed{' ' + where if where else ''}: {why}")

    def at(self, where: str) -> IKError:
        return IKError(self.model, self.why, where)


class ArmKinematics:
    """FK and IK of one serial chain ``base_frame -> tip_frame`` of a URDF."""

    def __init__(
        self,
        urdf_path: str | os.PathLike,
        tip_frame: str,
        joints: list[str] | None = None,
        base_frame: str | None = None,
        regularization: float = 1e-5,
    ):
        placo, pin = _import_placo()
        self._pin = pin
        from cernet_cli.readers import read_urdf

        urdf_path = Path(urdf_path)
        read_urdf(urdf_path, BackendError)  # a regular file, bounded in bytes and links, before PlaCo reads it
        self.urdf_path = urdf_path
        self.robot = placo.RobotWrapper(str(urdf_path), placo.Flags.ignore_collisions)
        model = self.robot.model
        frames = list(self.robot.frame_names())
        for f, what in ((tip_frame, "tip_frame"), (base_frame, "base_frame")):
            if f is not None and f not in frames:
                raise BackendError(f"{urdf_path.name}: no frame {f!r} ({what}); frames: {', '.join(frames)}")
        self.tip_frame = tip_frame
        # default base: the URDF's root link (the first body frame on PlaCo's floating base)
        self.base_frame = base_frame or next(
            f.name for f in model.frames if f.parentJoint == 1 and f.type == self._body_type(pin)
        )
        all_joints = [str(j) for j in self.robot.joint_names()]
        if joints is None:
            joints = self._chain(tip_frame, self.base_frame)
        unknown = [j for j in joints if j not in all_joints]
        if unknown:
            raise BackendError(f"{urdf_path.name}: no joint(s) {', '.join(unknown)}; joints: {', '.join(all_joints)}")
        self.joint_names: list[str] = list(joints)
        self._qi = np.array([self.robot.get_joint_offset(j) for j in self.joint_names])
        lim = np.array([self.robot.get_joint_limits(j) for j in self.joint_names], dtype=float)
        self.lower, self.upper = lim[:, 0].copy(), lim[:, 1].copy()

        # FK straight from Pinocchio on its own data (cheaper than a full PlaCo kinematics update)
        self._data = model.createData()
        self._tip_id = self._fid(tip_frame)
        self._q_full = self.robot.state.q.copy()  # neutral: fbase identity, all joints 0
        self._q_neutral = self._q_full.copy()
        pin.framesForwardKinematics(model, self._data, self._q_full)
        self.T_world_base = self._data.oMf[self._fid(self.base_frame)].homogeneous.copy()
        self._R_base_world = self.T_world_base[:3, :3].T
        self._p_world_base = self.T_world_base[:3, 3].copy()

        # IK: one position task on the tip, floating base and the other joints masked
        self.solver = placo.KinematicsSolver(self.robot)
        self.solver.mask_fbase(True)
        self.solver.enable_velocity_limits(False)
        self.solver.enable_joint_limits(True)
        for j in all_joints:
            if j not in self.joint_names:
                self.solver.mask_dof(j)
        self.task = self.solver.add_position_task(tip_frame, np.zeros(3))
        self.task.configure("tip", "soft", 1.0)
        if regularization > 0:
            self.solver.add_regularization_task(regularization)

    def _fid(self, name: str) -> int:
        """Frame id by name, preferring the link (a fixed joint may share a link's name)."""
        model, pin = self.robot.model, self._pin
        if model.existFrame(name, pin.FrameType.BODY):
            return model.getFrameId(name, pin.FrameType.BODY)
        return model.getFrameId(name)

    @staticmethod
    def _body_type(pin):
        return pin.FrameType.BODY

    def _chain(self, tip_frame: str, base_frame: str) -> list[str]:
        """Names of the moving joints from base_frame down to tip_frame."""
        model = self.robot.model
        base_joint = model.frames[self._fid(base_frame)].parentJoint
        j = model.frames[self._fid(tip_frame)].parentJoint
        chain = []
        while j > 1 and j != base_joint:  # 0 = universe, 1 = PlaCo's floating base
            if model.joints[j].nq == 1:
                chain.append(model.names[j])
            j = model.parents[j]
        if not chain:
            raise BackendError(f"{self.urdf_path.name}: no moving joint between {base_frame!r} and {tip_frame!r}")
        return chain[::-1]

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def _check(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1)
        if q.shape[0] != self.n:
            raise ValueError(f"expected {self.n} joint angles ({', '.join(self.joint_names)}), got {q.shape[0]}")
        return q

    def clip(self, q) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def fk_pose(self, q) -> np.ndarray:
        """(4, 4) pose of the tip in the base frame."""
        self._q_full[self._qi] = self._check(q)
        pin, model = self._pin, self.robot.model
        pin.forwardKinematics(model, self._data, self._q_full)
        T = pin.updateFramePlacement(model, self._data, self._tip_id).homogeneous
        out = np.eye(4)
        out[:3, :3] = self._R_base_world @ T[:3, :3]
        out[:3, 3] = self._R_base_world @ (T[:3, 3] - self._p_world_base)
        return out

    def fk(self, q) -> np.ndarray:
        """(3,) tip position in the base frame (m)."""
        self._q_full[self._qi] = self._check(q)
        pin, model = self._pin, self.robot.model
        pin.forwardKinematics(model, self._data, self._q_full)
        p = pin.updateFramePlacement(model, self._data, self._tip_id).translation
        return self._R_base_world @ (p - self._p_world_base)

    def ik(self, q0, target_xyz, max_joint_step: float | None = None, iters: int = 1) -> np.ndarray:
        """Joint angles moving the tip from configuration ``q0`` towards ``target_xyz`` (base frame).

        ``iters`` PlaCo QP steps (each a linearised, joint-limited step), then each joint's change
        is bounded by ``max_joint_step`` (rad) when given.  The result is within the joint limits.
        A solver failure is an ``IKError`` naming the model.
        """
        q0 = self.clip(self._check(q0))
        target = np.asarray(target_xyz, dtype=float).reshape(3)
        q_full = self._q_neutral.copy()
        q_full[self._qi] = q0
        self.robot.state.q = q_full
        self.task.target_world = self.T_world_base[:3, :3] @ target + self._p_world_base
        try:
            for _ in range(max(1, int(iters))):
                self.robot.update_kinematics()
                self.solver.solve(True)
        except RuntimeError as e:  # PlaCo's QPError ("Infeasible QP"), raised as a RuntimeError
            raise IKError(str(self.urdf_path), " ".join(str(e).split()) or type(e).__name__) from None
        q = np.asarray(self.robot.state.q)[self._qi].copy()
        if not np.all(np.isfinite(q)):
            raise IKError(str(self.urdf_path), "the solver returned non-finite joint angles (is the model's geometry sane?)")
        if max_joint_step is not None:
            q = q0 + np.clip(q - q0, -max_joint_step, max_joint_step)
        return self.clip(q)
