"""A simulated Reachy 2021 left arm, served over the Reachy SDK's own gRPC API.

The unmodified ``reachy-sdk`` 0.7.0 client connects to it exactly as it would to the robot
(``ReachySDK('127.0.0.1', sdk_port=port)``), so ``cernet ... --backend reachy -o host=127.0.0.1``
can be rehearsed, and tested, without a robot.  What it serves (SPEC §6.2):

- ``reachy.sdk.joint.JointService``: GetAllJointsId, GetJointsState, StreamJointsState,
  SendJointsCommands, StreamJointsCommands (compliant, goal_position, speed_limit, torque_limit);
- ``reachy.sdk.fan.FanControllerService``: GetAllFansId, GetFansState, SendFansCommands (one fan);
- ``reachy.sdk.joint.SensorService``: GetAllForceSensorsId (none), GetSensorsState,
  StreamSensorStates;
- ``reachy.sdk.kinematics.ArmKinematics``: ComputeArmFK, ComputeArmIK (radians on the wire, the
  pose a row-major 4x4 in the torso frame, metres).

Cameras (port 50057) and the restart service (50059) are not served; the SDK does not need them.

The joints are driven by a joint-level arm (``arm``): stiff joints track their goal positions
with a first-order lag and a velocity limit, compliant joints follow a simulated person's hand
(``set_hand``) when one is given and otherwise stay where they are.  Time is real time: a physics
thread steps the arm at ``rate`` Hz.  ``stop()`` cuts every client off at once, as a robot that
loses power or network would (the fault tests use it mid-recording).
"""

from __future__ import annotations

import threading
import time
from concurrent import futures
from typing import Callable, Optional

import numpy as np

import reachy_sdk_api  # noqa: F401  (puts the generated modules on sys.path, as the SDK expects)
import grpc
from google.protobuf.empty_pb2 import Empty  # noqa: F401
from google.protobuf.timestamp_pb2 import Timestamp
from google.protobuf.wrappers_pb2 import BoolValue, FloatValue, UInt32Value
from reachy_sdk_api import (arm_kinematics_pb2 as akpb, arm_kinematics_pb2_grpc as akgrpc,
                            fan_pb2 as fanpb, fan_pb2_grpc as fangrpc, joint_pb2 as jpb,
                            joint_pb2_grpc as jgrpc, kinematics_pb2 as kpb,
                            sensor_pb2 as spb, sensor_pb2_grpc as sgrpc)

# --- the Reachy 2021 left arm (SPEC §6.1) -----------------------------------------------------
ARM_JOINTS = ("l_shoulder_pitch", "l_shoulder_roll", "l_arm_yaw", "l_elbow_pitch",
              "l_forearm_yaw", "l_wrist_pitch", "l_wrist_roll")
GRIPPER = "l_gripper"
# joint origin (xyz in the parent frame), axis, limits (deg); the fixed tip offset after the last
_CHAIN = (
    ((0, 0.19, 0), "y", (-150, 90)),
    ((0, 0, 0), "x", (-10, 180)),
    ((0, 0, 0), "z", (-90, 90)),
    ((0, 0, -0.28), "y", (-125, 0)),
    ((0, 0, 0), "z", (-100, 100)),
    ((0, 0, -0.25), "y", (-45, 45)),
    ((0, 0, -0.0325), "x", (-45, 45)),
)
TIP_OFFSET = np.array([0.0, 0.012, -0.085])
LOWER = np.deg2rad([c[2][0] for c in _CHAIN])
UPPER = np.deg2rad([c[2][1] for c in _CHAIN])
# The SDK server's default IK seed is the elbow-90° pose (SPEC §6.2).
IK_SEED = np.deg2rad([0, 0, 0, -90, 0, 0, 0])
# The authors' home pose (SPEC §6.1).
HOME_POSE = np.array([[-0.029, 0.284, -0.959, 0.346],
                      [0.024, 0.959, 0.283, 0.247],
                      [0.999, -0.015, -0.035, -0.319],
                      [0.0, 0.0, 0.0, 1.0]])


def _rot(axis: str, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


_AXES = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}


class ChainKinematics:
    """FK/IK of the 7-joint chain of SPEC §6.1 in numpy (the server's own model).

    ``ik`` is damped least squares on the position error plus a weakly weighted orientation
    error, inside the joint limits; it reports failure when the tip ends more than ``tol`` m away.
    """

    def __init__(self, orientation_weight: float = 0.05, tol: float = 5e-3):
        self.w_rot = orientation_weight
        self.tol = tol

    def _frames(self, q):
        R, p = np.eye(3), np.zeros(3)
        joints = []
        for (xyz, axis, _), qi in zip(_CHAIN, q):
            p = p + R @ np.asarray(xyz, float)
            joints.append((p.copy(), R @ _AXES[axis]))
            R = R @ _rot(axis, qi)
        return joints, R, p + R @ TIP_OFFSET

    def fk_pose(self, q) -> np.ndarray:
        _, R, p = self._frames(np.asarray(q, float))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, p
        return T

    def fk(self, q) -> np.ndarray:
        return self._frames(np.asarray(q, float))[2]

    def ik(self, T: np.ndarray, q0=None, iters: int = 100) -> tuple[np.ndarray, bool]:
        q = np.clip(np.asarray(IK_SEED if q0 is None else q0, float), LOWER, UPPER)
        p_goal, R_goal = T[:3, 3], T[:3, :3]
        lam = 1e-2
        for _ in range(iters):
            joints, R, p = self._frames(q)
            e_p = p_goal - p
            if np.linalg.norm(e_p) < 1e-4:
                break
            Re = R_goal @ R.T
            e_r = 0.5 * np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])
            J = np.zeros((6, 7))
            for i, (pj, aj) in enumerate(joints):
                J[:3, i] = np.cross(aj, p - pj)
                J[3:, i] = aj * self.w_rot
            e = np.concatenate([e_p, e_r * self.w_rot])
            dq = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), e)
            q = np.clip(q + dq, LOWER, UPPER)
        ok = bool(np.linalg.norm(self.fk(q) - p_goal) < self.tol)
        return q, ok


class MiniArm:
    """The server's own joint-level arm (used when the simulator's SimArm is not installed).

    Stiff: each joint tracks its goal with a first-order lag ``tau`` and a velocity limit.
    Compliant: the joints follow ``hand(t)`` (a tip position, t = seconds since the arm was made
    compliant) through IK, as a person's hand would move them; with no hand they stay put.
    """

    def __init__(self, kin: ChainKinematics | None = None, tau: float = 0.04, vmax: float = 3.0):
        self.kin = kin or ChainKinematics()
        self.joint_names = ARM_JOINTS
        self.q = np.clip(IK_SEED.copy(), LOWER, UPPER)
        self.goal = self.q.copy()
        self.compliant = False
        self.tau, self.vmax = tau, vmax
        self.hand: Optional[Callable[[float], Optional[np.ndarray]]] = None
        self._t_compliant = 0.0

    def set_joint_goals(self, q) -> None:
        self.goal = np.clip(np.asarray(q, float), LOWER, UPPER)

    def set_compliant(self, on: bool) -> None:
        if on and not self.compliant:
            self._t_compliant = 0.0
        self.compliant = bool(on)

    def step(self, dt: float) -> None:
        if self.compliant:
            self._t_compliant += dt
            target = self.hand(self._t_compliant) if self.hand is not None else None
            if target is not None:
                T = self.kin.fk_pose(self.q)
                T[:3, 3] = target
                q, _ = self.kin.ik(T, self.q, iters=10)
                self.q = q
            return
        dq = (self.goal - self.q) * min(1.0, dt / self.tau)
        self.q = np.clip(self.q + np.clip(dq, -self.vmax * dt, self.vmax * dt), LOWER, UPPER)

    def tip_position(self) -> np.ndarray:
        return self.kin.fk(self.q)


def letter_hand(traj: np.ndarray, dt: float = 0.05, delay: float = 0.0):
    """A person's hand that draws ``traj`` (T, 3) at ``dt`` s per sample, starting ``delay`` s
    after the arm is made compliant; before it the hand is at the first point, after it at the last."""
    traj = np.asarray(traj, float)

    def hand(t: float) -> np.ndarray:
        i = (t - delay) / dt
        if i <= 0:
            return traj[0]
        if i >= len(traj) - 1:
            return traj[-1]
        k = int(i)
        return traj[k] + (i - k) * (traj[k + 1] - traj[k])
    return hand


# --- the gRPC services ------------------------------------------------------------------------
def _stamp() -> Timestamp:
    ts = Timestamp()
    ts.GetCurrentTime()
    return ts


class _Joint:
    """Register values of one joint (radians for positions)."""

    def __init__(self, name: str, uid: int):
        self.name, self.uid = name, uid
        self.present_position = 0.0
        self.present_speed = 0.0
        self.goal_position = 0.0
        self.compliant = False
        self.speed_limit = 0.0
        self.torque_limit = 100.0
        self.temperature = 37.0


class ReachySimServer:
    """The simulated Reachy: ``with ReachySimServer(port=0) as srv: ReachySDK('127.0.0.1', sdk_port=srv.port)``.

    ``port=0`` picks a free port.  ``arm`` is a joint-level arm with ``joint_names, q,
    set_joint_goals, set_compliant, step, tip_position`` (default: ``MiniArm``).
    """

    def __init__(self, port: int = 50055, host: str = "127.0.0.1", arm=None, rate: float = 100.0,
                 max_workers: int = 32, kinematics: ChainKinematics | None = None):
        self.host, self.requested_port = host, port
        self.kin = kinematics or ChainKinematics()
        self.arm = arm if arm is not None else MiniArm(self.kin)
        self.rate = rate
        self.max_workers = max_workers
        self.lock = threading.RLock()
        self.joints = [_Joint(n, i) for i, n in enumerate(tuple(ARM_JOINTS) + (GRIPPER,))]
        self.by_uid = {j.uid: j for j in self.joints}
        self.by_name = {j.name: j for j in self.joints}
        for j, q in zip(self.joints, self.arm.q):
            j.present_position = j.goal_position = float(q)
        self.counts: dict[str, int] = {}          # RPC calls served, by method name
        self._stop = threading.Event()
        self._server: grpc.Server | None = None
        self._physics: threading.Thread | None = None
        self.port: int | None = None

    # --- life cycle ---
    def start(self) -> int:
        self._stop.clear()
        self._server = grpc.server(futures.ThreadPoolExecutor(max_workers=self.max_workers,
                                                              thread_name_prefix="reachy-sim"))
        jgrpc.add_JointServiceServicer_to_server(_JointService(self), self._server)
        fangrpc.add_FanControllerServiceServicer_to_server(_FanService(self), self._server)
        sgrpc.add_SensorServiceServicer_to_server(_SensorService(self), self._server)
        akgrpc.add_ArmKinematicsServicer_to_server(_ArmKinematicsService(self), self._server)
        port = self._server.add_insecure_port(f"{self.host}:{self.requested_port}")
        if port == 0:
            raise OSError(f"cannot listen on {self.host}:{self.requested_port} (port in use?)")
        self.port = port
        self._server.start()
        self._physics = threading.Thread(target=self._run_physics, name="reachy-sim-physics", daemon=True)
        self._physics.start()
        return port

    def stop(self, grace: float | None = 0) -> None:
        """Stop serving now: every client stream is cut (as a robot losing power would)."""
        self._stop.set()
        if self._server is not None:
            self._server.stop(grace).wait(5)
            self._server = None
        if self._physics is not None:
            self._physics.join(2)
            self._physics = None

    def wait(self) -> None:
        while not self._stop.wait(0.5):
            pass

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()
        return False

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    # --- the simulated person ---
    def set_hand(self, hand: Optional[Callable[[float], Optional[np.ndarray]]]) -> None:
        """``hand(t) -> tip xyz`` moves the compliant arm (t = s since it was made compliant)."""
        with self.lock:
            self.arm.hand = hand

    # --- physics ---
    def _run_physics(self) -> None:
        dt = 1.0 / self.rate
        nxt = time.perf_counter()
        while not self._stop.is_set():
            with self.lock:
                q_before = np.array(self.arm.q, float)
                self.arm.step(dt)
                q = np.array(self.arm.q, float)
                for j, qi, qb in zip(self.joints, q, q_before):
                    j.present_position = float(qi)
                    j.present_speed = float((qi - qb) / dt)
                    if j.compliant:
                        j.goal_position = float(qi)
                g = self.by_name[GRIPPER]
                if not g.compliant:
                    g.present_position += (g.goal_position - g.present_position) * min(1.0, dt / 0.05)
            nxt += dt
            delay = nxt - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                nxt = time.perf_counter()

    # --- registers ---
    def count(self, name: str) -> None:
        self.counts[name] = self.counts.get(name, 0) + 1

    def resolve(self, jid) -> _Joint:
        kind = jid.WhichOneof("id")
        j = self.by_uid.get(jid.uid) if kind == "uid" else self.by_name.get(jid.name)
        if j is None:
            raise KeyError(f"unknown joint {jid}")
        return j

    def state(self, j: _Joint, fields) -> jpb.JointState:
        F = jpb.JointField
        want = set(fields) or {F.ALL}
        every = F.ALL in want
        s = jpb.JointState()
        if every or F.NAME in want:
            s.name = j.name
        if every or F.UID in want:
            s.uid.CopyFrom(UInt32Value(value=j.uid))
        if every or F.PRESENT_POSITION in want:
            s.present_position.CopyFrom(FloatValue(value=j.present_position))
        if every or F.PRESENT_SPEED in want:
            s.present_speed.CopyFrom(FloatValue(value=j.present_speed))
        if every or F.PRESENT_LOAD in want:
            s.present_load.CopyFrom(FloatValue(value=0.0))
        if every or F.TEMPERATURE in want:
            s.temperature.CopyFrom(FloatValue(value=j.temperature))
        if every or F.COMPLIANT in want:
            s.compliant.CopyFrom(BoolValue(value=j.compliant))
        if every or F.GOAL_POSITION in want:
            s.goal_position.CopyFrom(FloatValue(value=j.goal_position))
        if every or F.SPEED_LIMIT in want:
            s.speed_limit.CopyFrom(FloatValue(value=j.speed_limit))
        if every or F.TORQUE_LIMIT in want:
            s.torque_limit.CopyFrom(FloatValue(value=j.torque_limit))
        if every or F.PID in want:
            s.pid.pid.CopyFrom(jpb.PIDGains(p=32.0, i=0.0, d=0.0))
        return s

    def states(self, request) -> jpb.JointsState:
        with self.lock:
            joints = [self.resolve(i) for i in request.ids] if request.ids else self.joints
            return jpb.JointsState(ids=[jpb.JointId(uid=j.uid) for j in joints],
                                   states=[self.state(j, request.requested_fields) for j in joints],
                                   timestamp=_stamp())

    def apply(self, cmd: jpb.JointsCommand) -> bool:
        """Apply joint commands (positions in radians).  Non-finite goals are refused."""
        ok = True
        with self.lock:
            arm_changed = compliance_changed = False
            for c in cmd.commands:
                try:
                    j = self.resolve(c.id)
                except KeyError:
                    ok = False
                    continue
                if c.HasField("compliant") and c.compliant.value != j.compliant:
                    j.compliant = c.compliant.value
                    compliance_changed = True
                    if not j.compliant:          # stiffening: hold where it is (as the robot does)
                        j.goal_position = j.present_position
                        arm_changed = True
                if c.HasField("goal_position"):
                    v = c.goal_position.value
                    if not np.isfinite(v):
                        ok = False
                        continue
                    if not j.compliant:
                        j.goal_position = float(v)
                        arm_changed = True
                if c.HasField("speed_limit"):
                    j.speed_limit = c.speed_limit.value
                if c.HasField("torque_limit"):
                    j.torque_limit = c.torque_limit.value
            arm = [self.by_name[n] for n in ARM_JOINTS]
            if compliance_changed:
                # the joint-level arm is compliant as a whole when its first joint is
                self.arm.set_compliant(arm[0].compliant)
            if arm_changed:
                goals = np.clip([j.goal_position for j in arm], LOWER, UPPER)
                for j, g in zip(arm, goals):
                    j.goal_position = float(g)
                self.arm.set_joint_goals(goals)
        return ok

    def wait_stream(self, context, period: float) -> bool:
        """Sleep one stream period; False when the client left or the server stops."""
        end = time.monotonic() + period
        while True:
            if self._stop.is_set() or not context.is_active():
                return False
            left = end - time.monotonic()
            if left <= 0:
                return True
            self._stop.wait(min(left, 0.1))


class _JointService(jgrpc.JointServiceServicer):
    def __init__(self, sim: ReachySimServer):
        self.sim = sim

    def GetAllJointsId(self, request, context):
        self.sim.count("GetAllJointsId")
        return jpb.JointsId(names=[j.name for j in self.sim.joints], uids=[j.uid for j in self.sim.joints])

    def GetJointsState(self, request, context):
        self.sim.count("GetJointsState")
        try:
            return self.sim.states(request)
        except KeyError as e:
            context.abort(grpc.StatusCode.NOT_FOUND, str(e))

    def StreamJointsState(self, request, context):
        self.sim.count("StreamJointsState")
        period = 1.0 / max(request.publish_frequency, 0.01)
        while True:
            try:
                yield self.sim.states(request.request)
            except KeyError as e:
                context.abort(grpc.StatusCode.NOT_FOUND, str(e))
            if not self.sim.wait_stream(context, period):
                return

    def SendJointsCommands(self, request, context):
        self.sim.count("SendJointsCommands")
        return jpb.JointsCommandAck(success=self.sim.apply(request))

    def StreamJointsCommands(self, request_iterator, context):
        self.sim.count("StreamJointsCommands")
        ok = True
        for cmd in request_iterator:
            if self.sim.stopped:
                break
            ok = self.sim.apply(cmd) and ok
        return jpb.JointsCommandAck(success=ok)


class _FanService(fangrpc.FanControllerServiceServicer):
    def __init__(self, sim: ReachySimServer):
        self.sim = sim
        self.on = False

    def GetAllFansId(self, request, context):
        self.sim.count("GetAllFansId")
        return fanpb.FansId(names=["l_elbow_fan"], uids=[0])

    def GetFansState(self, request, context):
        self.sim.count("GetFansState")
        return fanpb.FansState(ids=list(request.ids), states=[fanpb.FanState(on=self.on) for _ in request.ids])

    def SendFansCommands(self, request, context):
        self.sim.count("SendFansCommands")
        for c in request.commands:
            self.on = c.on
        return fanpb.FansCommandAck(success=True)


class _SensorService(sgrpc.SensorServiceServicer):
    """No force sensor on this arm (the gripper's is not simulated)."""

    def __init__(self, sim: ReachySimServer):
        self.sim = sim

    def GetAllForceSensorsId(self, request, context):
        self.sim.count("GetAllForceSensorsId")
        return spb.SensorsId()

    def GetSensorsState(self, request, context):
        self.sim.count("GetSensorsState")
        return spb.SensorsState(timestamp=_stamp())

    def StreamSensorStates(self, request, context):
        self.sim.count("StreamSensorStates")
        period = 1.0 / max(request.publish_frequency, 0.01)
        while True:
            yield spb.SensorsState(timestamp=_stamp())
            if not self.sim.wait_stream(context, period):
                return


class _ArmKinematicsService(akgrpc.ArmKinematicsServicer):
    def __init__(self, sim: ReachySimServer):
        self.sim = sim

    def _check_side(self, side, context):
        if side != akpb.ArmSide.LEFT:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "this simulated Reachy has only a left arm")

    def _chain_ids(self):
        return [jpb.JointId(uid=self.sim.by_name[n].uid) for n in ARM_JOINTS]

    def ComputeArmFK(self, request, context):
        self.sim.count("ComputeArmFK")
        self._check_side(request.arm_position.side, context)
        q = np.array(request.arm_position.positions.positions, float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            return akpb.ArmFKSolution(success=False)
        T = self.sim.kin.fk_pose(q)
        return akpb.ArmFKSolution(success=True, end_effector=akpb.ArmEndEffector(
            side=request.arm_position.side, pose=kpb.Matrix4x4(data=T.flatten().tolist())))

    def ComputeArmIK(self, request, context):
        self.sim.count("ComputeArmIK")
        self._check_side(request.target.side, context)
        T = np.array(request.target.pose.data, float)
        if T.shape != (16,) or not np.all(np.isfinite(T)):
            return akpb.ArmIKSolution(success=False)
        q0 = None
        if request.HasField("q0") and len(request.q0.positions) == 7:
            q0 = np.array(request.q0.positions, float)
        q, ok = self.sim.kin.ik(T.reshape(4, 4), q0)
        if not ok:
            return akpb.ArmIKSolution(success=False)
        return akpb.ArmIKSolution(success=True, arm_position=akpb.ArmJointPosition(
            side=request.target.side,
            positions=kpb.JointPosition(ids=self._chain_ids(), positions=q.tolist())))


def serve(port: int = 50055, host: str = "127.0.0.1", hand=None) -> ReachySimServer:
    """Start a simulated Reachy and return it (call ``.stop()`` to end it)."""
    srv = ReachySimServer(port=port, host=host)
    if hand is not None:
        srv.set_hand(hand)
    srv.start()
    return srv
