"""Build the MuJoCo model of an arm from its URDF at run time (no hand-written MJCF of the arm).

``build(urdf, tip_frame, ...)`` reads the URDF, gives every link that has no ``<inertial>`` the
Reachy 2021 number of the same name (``INERTIALS``, below), asks MuJoCo to compile it (its own
URDF importer, through ``MjSpec``), and adds what the arm lives in: the torso fixed to the world
(the URDF's root link has no joint), gravity, a table, a pen tip on the tip frame that touches
the table (a real contact: a sphere against a box, with friction), one motor per arm joint (the
servo model of ``servos.py`` computes its torque) and a site on the tip.

Inertial data (``INERTIALS``): Pollen Robotics' Reachy 2021 URDF (the masses, centres of mass and
inertia tensors of the left-arm links, in the link frames, which are the project's: the same
joint origins).  Two of its tensors are written in g·mm² (l_shoulder_x: ixx 6.887e4, a 158 g link;
l_gripper_thumb: ixx 1.088e5, 173 g): they are given here in kg·m² (× 1e-9).  The gripper finger
(35 g, the gripper held closed) is lumped into l_gripper_thumb as a point mass at its centre of
mass.  l_shoulder's tensor breaks the triangle inequality (principal moments 3.3e-4, 4.7e-5,
3.5e-5 kg·m²): its two small moments are raised to 0.51 of the large one (``_physical``).  Arm
total: 1.22 kg.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cernet_cli.robot.backend import BackendError


@dataclass(frozen=True)
class Inertial:
    mass: float  # kg
    com: tuple[float, float, float]  # m, link frame
    rpy: tuple[float, float, float]  # rad: the inertia frame
    inertia: tuple[float, float, float, float, float, float]  # kg·m²: ixx iyy izz ixy ixz iyz


INERTIALS = {
    "l_shoulder": Inertial(
        0.053, (-0.016, 0.044, 0.0), (-1.57, 1.57, 0.0), (3.308e-4, 4.650e-5, 3.545e-5, 9.972e-8, -2.037e-9, 2.113e-6)
    ),
    "l_shoulder_x": Inertial(
        0.158, (0.0, 0.0, -0.019), (0.0, 0.0, 0.0), (6.887e-5, 7.895e-5, 4.235e-5, 5.393e-9, -9.155e-7, 4.512e-10)
    ),
    "l_upper_arm": Inertial(
        0.430, (-0.004, 0.0, -0.1426), (0.0, 0.0, 0.0), (3.264e-3, 3.345e-3, 2.616e-4, -4.027e-8, 1.395e-4, 1.885e-6)
    ),
    "l_forearm": Inertial(
        0.162, (-0.008, 0.0, -0.058), (0.0, 0.0, 0.0), (2.532e-4, 2.538e-4, 1.234e-4, -2.999e-8, 1.448e-5, -4.323e-8)
    ),
    "l_wrist": Inertial(
        0.197, (0.0, 0.0, -0.193), (0.0, 0.0, 0.0), (6.157e-4, 6.280e-4, 1.050e-4, 5.706e-8, -1.045e-5, 4.862e-7)
    ),
    "l_wrist2hand": Inertial(
        0.01, (0.0, 0.0, 0.014), (0.0, 0.0, 0.0), (6.750e-6, 6.060e-6, 5.774e-6, 3.732e-11, -1.581e-11, -1.746e-12)
    ),
    "l_gripper_thumb": Inertial(
        0.173, (0.032, 0.008, 0.0), (0.0, 1.57, 0.0), (1.088e-4, 1.422e-4, 2.116e-4, 3.479e-5, 1.357e-6, -7.930e-7)
    ),
}
# the closed gripper's finger (35 g at its centre of mass, thumb frame): lumped into the thumb
FINGER_MASS, FINGER_COM = 0.035, np.array([0.005, 0.037 - 0.043, -0.03998])
PEN_RADIUS = 0.004  # m: the pen tip sphere, centred on the tip frame


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    cx, sx, cy, sy, cz, sz = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _tensor(i: Inertial) -> np.ndarray:
    """The inertia tensor about the centre of mass, in the link frame."""
    xx, yy, zz, xy, xz, yz = i.inertia
    local = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    R = _rpy_matrix(i.rpy)
    return R @ local @ R.T


def _with_point_mass(i: Inertial, m: float, p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, com, tensor about the com, link frame) of ``i`` plus a point mass ``m`` at ``p``."""
    c0 = np.array(i.com)
    M = i.mass + m
    c = (i.mass * c0 + m * p) / M

    def shift(mass, r):
        return mass * (r @ r * np.eye(3) - np.outer(r, r))

    I = _tensor(i) + shift(i.mass, c0 - c) + shift(m, p - c)
    return M, c, I


def _physical(I: np.ndarray) -> np.ndarray:
    """``I`` with its principal moments made to satisfy the triangle inequality (each <= the sum
    of the other two): the smaller ones are raised to 0.51 of the largest where they fall short."""
    w, V = np.linalg.eigh(I)
    big = w.argmax()
    others = [k for k in range(3) if k != big]
    if w[others].sum() < w[big]:
        w[others] = np.maximum(w[others], 0.51 * w[big])
    return V @ np.diag(w) @ V.T


def _inertial_xml(name: str) -> str:
    i = INERTIALS[name]
    if name == "l_gripper_thumb":
        M, c, I = _with_point_mass(i, FINGER_MASS, FINGER_COM)
    else:
        M, c, I = i.mass, np.array(i.com), _tensor(i)
    I = _physical(I)
    return (
        f'<inertial><origin xyz="{c[0]:.6g} {c[1]:.6g} {c[2]:.6g}" rpy="0 0 0"/><mass value="{M:.6g}"/>'
        f'<inertia ixx="{I[0, 0]:.6g}" iyy="{I[1, 1]:.6g}" izz="{I[2, 2]:.6g}" ixy="{I[0, 1]:.6g}" '
        f'ixz="{I[0, 2]:.6g}" iyz="{I[1, 2]:.6g}"/></inertial>'
    )


def urdf_for_physics(urdf: str | Path) -> str:
    """The URDF's text ready for MuJoCo: links without ``<inertial>`` get ``INERTIALS`` (by name),
    the URDF's own ``<mujoco>`` element is replaced by the compiler settings used here."""
    from cernet_cli.readers import read_urdf

    path = Path(urdf)
    text = read_urdf(path, BackendError)  # a regular file, bounded in bytes and links (cernet_cli.readers)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise BackendError(f"{path}: cannot read the URDF ({e})") from None
    if root.tag != "robot":
        raise BackendError(f"{path}: not a URDF (root element <{root.tag}>, expected <robot>)")
    for el in root.findall("mujoco"):
        root.remove(el)
    for link in root.findall("link"):
        name = link.get("name", "")
        if link.find("inertial") is None and name in INERTIALS:
            link.insert(0, ET.fromstring(_inertial_xml(name)))
        for el in link.findall("visual"):
            link.remove(el)
    # fusestatic off: the tip frame stays a body; the URDF's collision shapes stay out of contact
    root.insert(
        0,
        ET.fromstring(
            '<mujoco><compiler fusestatic="false" discardvisual="true" angle="radian" inertiafromgeom="false"/></mujoco>'
        ),
    )
    return ET.tostring(root, encoding="unicode")


def _one_line(e: Exception) -> str:
    msg = " ".join(str(e).split())
    return re.sub(r"^Error: ", "", msg)


def build(
    urdf: str | Path,
    tip_frame: str,
    joints: list[str],
    servos,
    table_z: float,
    timestep: float = 0.002,
    friction: float = 0.3,
    hand_timeconst: float = 0.03,
):
    """(MjModel, ids) for the arm of ``urdf``; ``servos`` is a ``ServoBank`` (one per joint of
    ``joints``).  Each joint gets two actuators in group 1 (off when compliant, through
    ``opt.disableactuator``): a proportional one, k (goal - q) clipped to the stall torque (the
    saturated duty), and the motor's back-EMF damper, -kd q'; the joint's actuator force is
    clipped to the stall torque.  The hand: a mocap body joined to the tip by a soft ``connect``
    equality (off unless the person holds the tip)."""
    import mujoco

    text = urdf_for_physics(urdf)
    try:
        spec = mujoco.MjSpec.from_string(text)
    except Exception as e:  # mujoco raises ValueError with the parser's message
        raise BackendError(f"{urdf}: MuJoCo cannot read this URDF: {_one_line(e)}") from None
    names = {b.name for b in spec.bodies}
    if tip_frame not in names:
        raise BackendError(f"{urdf}: no link {tip_frame!r} (the tip frame) for MuJoCo")
    spec.option.timestep = float(timestep)
    for g in spec.geoms:  # the URDF's shapes: no contact (pen and table only)
        g.contype, g.conaffinity = 0, 0
    tip = spec.body(tip_frame)
    tip.add_site(name="cernet_tip", pos=[0, 0, 0], size=[0.005, 0, 0])
    pen = tip.add_geom(
        name="cernet_pen", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[PEN_RADIUS, 0, 0], friction=[friction, 0.005, 0.0001]
    )
    pen.contype, pen.conaffinity = 1, 0
    table = spec.worldbody.add_geom(
        name="cernet_table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.6, 0.8, 0.02],
        pos=[0.3, 0.2, table_z - 0.02],
        friction=[friction, 0.005, 0.0001],
    )
    table.contype, table.conaffinity = 0, 1
    hand = spec.worldbody.add_body(name="cernet_hand", mocap=True)
    hand.add_site(name="cernet_hand", size=[0.005, 0, 0])
    grip = spec.add_equality(
        name="cernet_grip",
        type=mujoco.mjtEq.mjEQ_CONNECT,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        name1="cernet_hand",
        name2="cernet_tip",
        active=False,
    )
    grip.solref = [hand_timeconst, 1.0]
    known = {j.name: j for j in spec.joints}
    missing = [j for j in joints if j not in known]
    if missing:
        raise BackendError(f"{urdf}: MuJoCo has no joint {', '.join(missing)}")
    for i, name in enumerate(joints):
        j, s = known[name], servos.servos[i]
        j.armature, j.frictionloss = s.armature, s.frictionloss
        j.actfrclimited, j.actfrcrange = 1, [-servos.tau[i], servos.tau[i]]  # mjLIMITED_TRUE
        k = float(servos.stiffness[i])
        spec.add_actuator(
            name=f"{name}_p",
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            group=1,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED,
            gainprm=[k] + [0] * 9,
            biastype=mujoco.mjtBias.mjBIAS_AFFINE,
            biasprm=[0, -k] + [0] * 8,
            forcelimited=1,
            forcerange=[-servos.tau[i], servos.tau[i]],
        )
        spec.add_actuator(
            name=f"{name}_emf",
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            group=1,
            gaintype=mujoco.mjtGain.mjGAIN_AFFINE,
            gainprm=[0, 0, -float(servos.kd[i])] + [0] * 7,
            biastype=mujoco.mjtBias.mjBIAS_NONE,
            ctrllimited=1,
            ctrlrange=[0, 1],
        )
    try:
        model = spec.compile()
    except Exception as e:
        raise BackendError(f"{urdf}: MuJoCo cannot compile this URDF: {_one_line(e)}") from None
    obj = mujoco.mjtObj
    jid = [mujoco.mj_name2id(model, obj.mjOBJ_JOINT, j) for j in joints]
    ids = {
        "tip_body": mujoco.mj_name2id(model, obj.mjOBJ_BODY, tip_frame),
        "tip_site": mujoco.mj_name2id(model, obj.mjOBJ_SITE, "cernet_tip"),
        "qpos": np.array([model.jnt_qposadr[i] for i in jid]),
        "dof": np.array([model.jnt_dofadr[i] for i in jid]),
        "ctrl_p": np.array([mujoco.mj_name2id(model, obj.mjOBJ_ACTUATOR, f"{j}_p") for j in joints]),
        "ctrl_emf": np.array([mujoco.mj_name2id(model, obj.mjOBJ_ACTUATOR, f"{j}_emf") for j in joints]),
        "hand": model.body_mocapid[mujoco.mj_name2id(model, obj.mjOBJ_BODY, "cernet_hand")],
        "grip": mujoco.mj_name2id(model, obj.mjOBJ_EQUALITY, "cernet_grip"),
        "pen": mujoco.mj_name2id(model, obj.mjOBJ_GEOM, "cernet_pen"),
        "table": mujoco.mj_name2id(model, obj.mjOBJ_GEOM, "cernet_table"),
    }
    return model, ids
