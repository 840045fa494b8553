"""The arm for the 3-D view: a URDF's kinematic chain as a stick figure, and where a backend's URDF is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


# --- arm kinematics for the stick figure and the joint transforms -----------------------------
class ArmModel:
    """What the viewer needs of a URDF: frame names per joint and a stick figure from FK."""

    def __init__(self, urdf: Path, tip_frame: str | None = None):
        import rerun.urdf as ru
        from scipy.spatial.transform import Rotation
        self._R = Rotation
        self.urdf = Path(urdf)
        tree = ru.UrdfTree.from_file_path(self.urdf)
        self.name = tree.name
        self.joints = []                              # (name, parent, child, origin quat, xyz, axis, type)
        for j in tree.joints():
            self.joints.append((j.name, j.parent_link, j.child_link, Rotation.from_euler("xyz", j.origin_rpy),
                                np.array(j.origin_xyz, float), np.array(j.axis, float), j.joint_type))
        self.moving = [j for j in self.joints if j[6] in ("revolute", "continuous", "prismatic")]
        self.prismatic = any(j[6] == "prismatic" for j in self.moving)
        self.pin = None
        try:
            import pinocchio as pin
            model = pin.buildModelFromUrdf(str(self.urdf))
            self.pin = (pin, model, model.createData())
            names = [f.name for f in model.frames]
            self.tip = model.getFrameId(tip_frame) if tip_frame and tip_frame in names else len(model.frames) - 1
            self.q_names = [model.names[i] for i in range(1, model.njoints)]
        except Exception:                             # no pinocchio, or a URDF it cannot read: no stick figure
            self.pin = None

    def transforms(self, joints: dict):
        """(translations, quaternions xyzw, parents, children) of the moving joints at ``joints``.

        URDF: the joint frame is the origin (xyz, fixed-axis rpy) followed by the joint's motion
        (a rotation by q about ``axis``, or a translation q * axis)."""
        tr, qs, par, ch = [], [], [], []
        for name, parent, child, r0, xyz, axis, kind in self.moving:
            v = float(joints.get(name, 0.0))
            if kind == "prismatic":
                tr.append(xyz + axis * v)
                qs.append(r0.as_quat())
            else:
                tr.append(xyz)
                qs.append((r0 * self._R.from_rotvec(axis / (np.linalg.norm(axis) or 1.0) * v)).as_quat())
            par.append(parent)
            ch.append(child)
        return np.array(tr), np.array(qs), par, ch

    def stick(self, joints: dict) -> np.ndarray | None:
        """(n, 3) positions from the base through every joint to the tip (serial arms)."""
        if self.pin is None:
            return None
        pin, model, data = self.pin
        q = np.array([float(joints.get(n, 0.0)) for n in self.q_names])
        pin.framesForwardKinematics(model, data, q)
        pts = [np.zeros(3)] + [data.oMi[i].translation.copy() for i in range(1, model.njoints)]
        pts.append(data.oMf[self.tip].translation.copy())
        return np.array(pts)


def find_arm(backend) -> tuple[Path, str | None] | None:
    """(URDF, tip frame) of a connected backend, from ``Backend.arm_description()``."""
    try:
        d = backend.arm_description()
    except Exception:
        return None
    return None if d is None else (Path(d.urdf), d.tip_frame)


def _joints(backend):
    if backend is None:
        return None
    try:
        return backend.joint_positions()
    except Exception:
        return None
