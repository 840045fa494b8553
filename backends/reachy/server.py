"""A simulated Reachy 2021 (its left arm; optionally a right one) served over the Reachy SDK's own gRPC API.

The unmodified ``reachy-sdk`` 0.7.0 client connects to it exactly as it would to the robot
(``ReachySDK('127.0.0.1', sdk_port=port)``), so ``cernet ... --backend reachy -o host=127.0.0.1``
can be rehearsed, and tested, without a robot.  What it serves (the RPCs the unmodified reachy-sdk 0.7.0 makes):

- ``reachy.sdk.joint.JointService``: GetAllJointsId, GetJointsState, StreamJointsState,
  SendJointsCommands, StreamJointsCommands (compliant, goal_position, speed_limit, torque_limit);
- ``reachy.sdk.fan.FanControllerService``: GetAllFansId, GetFansState, SendFansCommands (one fan);
- ``reachy.sdk.joint.SensorService``: GetAllForceSensorsId (none), GetSensorsState,
  StreamSensorStates;
- ``reachy.sdk.kinematics.ArmKinematics``: ComputeArmFK, ComputeArmIK (radians on the wire, the
  pose a row-major 4x4 in the torso frame, metres).

Cameras (port 50057) and the restart service (50059) are not served; the SDK does not need them.
Beside the Reachy's API, ``cernet.rehearsal.Person/Draw`` (JSON, ``rehearsal_handler``) lets a
rehearsed ``cernet record`` say which letter the simulated person is to draw next.
The right arm (``right_arm=True``) is the left one mirrored through the torso's y = 0 plane.

The joints are the simulator's joint-level arm (``cernet_backends.sim_world.SimArm``): stiff
joints track their goal positions with a first-order lag and a velocity limit, compliant joints
follow a simulated person's hand (``Person``, set with ``set_person``) and otherwise stay where
they are.  FK/IK are the project's ``ArmKinematics`` (Pinocchio/PlaCo).  Time is real time: a
physics thread steps the arm at ``rate`` Hz.  ``stop()`` cuts every client off at once, as a robot that
loses power or network would (the fault tests use it mid-recording).
"""

from __future__ import annotations

import os
import threading
import time
from concurrent import futures

import numpy as np

os.environ.setdefault("GRPC_VERBOSITY", "ERROR")
import grpc
import reachy_sdk_api  # noqa: F401,E402  (puts the generated modules on sys.path, as the SDK expects)
from google.protobuf.timestamp_pb2 import Timestamp
from google.protobuf.wrappers_pb2 import BoolValue, FloatValue, UInt32Value
from reachy_sdk_api import arm_kinematics_pb2 as akpb
from reachy_sdk_api import arm_kinematics_pb2_grpc as akgrpc
from reachy_sdk_api import fan_pb2 as fanpb
from reachy_sdk_api import fan_pb2_grpc as fangrpc
from reachy_sdk_api import joint_pb2 as jpb
from reachy_sdk_api import joint_pb2_grpc as jgrpc
from reachy_sdk_api import kinematics_pb2 as kpb
from reachy_sdk_api import sensor_pb2 as spb
from reachy_sdk_api import sensor_pb2_grpc as sgrpc

from cernet_cli.constants import DT

# the authors' home pose (backends/reachy2021.py) and the left <-> right reflection
from ..reachy2021 import HOME_POSE_LEFT as HOME_POSE  # noqa: F401 (HOME_POSE re-exported)
from ..reachy2021 import JOINTS as ARM_JOINTS
from ..reachy2021 import MIRROR
from ..sim_world import ELBOW_90, SimArm, varied_path

GRIPPER = "l_gripper"
# The right arm is the left one mirrored through the torso's y = 0 plane: its pitch joints (y axis)
# keep their sign, its roll and yaw joints (x and z axes) flip it, limits included.
MIRROR_SIGN = np.array([1.0, -1.0, -1.0, 1.0, -1.0, 1.0, -1.0])

IK_TOL = 5e-3  # m: ComputeArmIK reports failure when the tip would end farther away


def solve_ik(kin, T: np.ndarray, q0=None, tol: float = IK_TOL) -> tuple[np.ndarray, bool]:
    """Joint angles putting the tip at ``T[:3, 3]`` (PlaCo position IK from ``q0``).

    Position only: the simulated server ignores the pose's rotation (a real Reachy solves the
    whole pose).  Without ``q0`` it starts from the elbow-90° pose, as the Reachy server does.
    """
    q = kin.clip(np.asarray(ELBOW_90 if q0 is None else q0, float))
    target = np.asarray(T, float)[:3, 3]
    for _ in range(20):
        q = kin.ik(q, target, iters=10)
        err = float(np.linalg.norm(kin.fk(q) - target))
        if err < 1e-4:
            break
    return q, err < tol


class Person:
    """The simulated person of a rehearsal: each time the arm is made compliant, they take the
    gripper and draw the next trajectory of ``trajectories`` (K, T, 3) (a varied copy, as the
    sim's Demonstrator does), starting ``delay`` s later (the countdown) at ``dt`` s per sample;
    before that they hold it at the first point, after it at the last."""

    def __init__(self, trajectories, variation: str | float = "human", seed: int = 0, delay: float = 0.0, dt: float = DT):
        self.trajectories = np.asarray(trajectories, float).reshape(-1, *np.shape(trajectories)[-2:])
        self.variation, self.seed, self.delay, self.dt = variation, seed, float(delay), float(dt)
        self.count = 0  # demonstrations started
        self.path: np.ndarray | None = None
        self.t = 0.0
        self.asked: np.ndarray | None = None  # what the recording asked for next (``Rehearsal``)
        self.asked_take: int | None = None  # and the take's index in its file

    def begin(self) -> None:
        """The arm turned compliant: take it and draw what the recording asked for (``ask``), else the
        next of ``trajectories``."""
        if self.asked is not None:
            base, self.asked = self.asked, None
        else:
            base = self.trajectories[self.count % len(self.trajectories)]
        if self.asked_take is not None:  # a resumed recording: go on past the takes on disk
            self.count, self.asked_take = max(self.count, self.asked_take), None
        self.path = varied_path(base, self.variation, self.seed + self.count)
        self.count += 1
        self.t = 0.0

    def ask(self, trajectory, take: int | None = None) -> None:
        """Draw ``trajectory`` (T, 3) at the next compliant period (a rehearsed `cernet record` asks
        for the letter it is recording, so a compliant period it did not make cannot shift the labels);
        ``take``: its index in the recording's file, so that a recording resumed against a restarted
        server gets new variations, not the first ones again."""
        self.asked = np.asarray(trajectory, float).reshape(-1, 3)
        self.asked_take = None if take is None else int(take)

    def hand(self, dt: float) -> np.ndarray | None:
        """Where the hand is after another ``dt`` seconds."""
        if self.path is None:
            return None
        self.t += dt
        i = (self.t - self.delay) / self.dt
        if i <= 0:
            return self.path[0]
        if i >= len(self.path) - 1:
            return self.path[-1]
        k = int(i)
        return self.path[k] + (i - k) * (self.path[k + 1] - self.path[k])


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


class _Side:
    """One arm of the robot: its 7 chain joints and gripper (registers), and the joint-level
    ``SimArm`` that moves them.  The right arm's SimArm is a left arm in mirrored coordinates."""

    def __init__(self, name: str, arm: SimArm, first_uid: int):
        self.name, self.arm, self.kin = name, arm, arm.kin
        self.sign = np.ones(7) if name == "left" else MIRROR_SIGN
        prefix = name[0] + "_"
        names = [prefix + n[2:] for n in ARM_JOINTS] + [prefix + "gripper"]
        self.joints = [_Joint(n, first_uid + i) for i, n in enumerate(names)]
        self.chain, self.gripper = self.joints[:7], self.joints[7]
        for j, q in zip(self.chain, self.q()):
            j.present_position = j.goal_position = float(q)

    def q(self) -> np.ndarray:
        """Present joint angles of this arm (rad)."""
        return self.sign * np.asarray(self.arm.q, float)

    def clip(self, q) -> np.ndarray:
        return self.sign * self.kin.clip(self.sign * np.asarray(q, float))

    def fk_pose(self, q) -> np.ndarray:
        T = self.kin.fk_pose(self.sign * np.asarray(q, float))
        return T if self.name == "left" else MIRROR @ T @ MIRROR

    def ik(self, T, q0=None) -> tuple[np.ndarray, bool]:
        T = np.asarray(T, float) if self.name == "left" else MIRROR @ T @ MIRROR
        q, ok = solve_ik(self.kin, T, None if q0 is None else self.sign * np.asarray(q0, float))
        return self.sign * q, ok


class ReachySimServer:
    """The simulated Reachy: ``with ReachySimServer(port=0) as srv: ReachySDK('127.0.0.1', sdk_port=srv.port)``.

    ``port=0`` picks a free port.  ``arm`` is the left arm's ``SimArm`` (default: the Reachy 2021
    left arm at its home pose); ``right_arm=True`` adds a right arm (the left one mirrored).
    ``person`` moves the left arm whenever it is compliant.
    """

    def __init__(
        self,
        port: int = 50055,
        host: str = "127.0.0.1",
        arm: SimArm | None = None,
        person: Person | None = None,
        rate: float = 100.0,
        max_workers: int = 32,
        right_arm: bool = False,
    ):
        self.host, self.requested_port = host, port
        self.sides = {"left": _Side("left", arm if arm is not None else SimArm(), 0)}
        if right_arm:
            self.sides["right"] = _Side("right", SimArm(), 8)
        self.arm = self.sides["left"].arm
        self.kin = self.arm.kin
        self.person = person
        self.rate = rate
        self.max_workers = max_workers
        self.lock = threading.RLock()
        self.joints = [j for side in self.sides.values() for j in side.joints]
        self.by_uid = {j.uid: j for j in self.joints}
        self.by_name = {j.name: j for j in self.joints}
        self._side_of = {j.name: side for side in self.sides.values() for j in side.joints}
        self.counts: dict[str, int] = {}  # RPC calls served, by method name
        self._count_lock = threading.Lock()
        self._stop = threading.Event()
        self._server: grpc.Server | None = None
        self._physics: threading.Thread | None = None
        self.port: int | None = None

    # --- life cycle ---
    def start(self) -> int:
        self._stop.clear()
        self._server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=self.max_workers, thread_name_prefix="reachy-sim"),
            options=[("grpc.so_reuseport", 0)],
        )  # a port in use is refused, not shared
        jgrpc.add_JointServiceServicer_to_server(_JointService(self), self._server)
        fangrpc.add_FanControllerServiceServicer_to_server(_FanService(self), self._server)
        sgrpc.add_SensorServiceServicer_to_server(_SensorService(self), self._server)
        akgrpc.add_ArmKinematicsServicer_to_server(_ArmKinematicsService(self), self._server)
        self._server.add_generic_rpc_handlers((rehearsal_handler(self),))
        host = f"[{self.host.strip('[]')}]" if ":" in self.host else self.host  # gRPC's form of an IPv6 address
        port = self._server.add_insecure_port(f"{host}:{self.requested_port}")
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
    def set_person(self, person: Person | None) -> None:
        """Who moves the arm when it is made compliant (None: nobody, it stays put)."""
        with self.lock:
            self.person = person

    # --- physics ---
    def _run_physics(self) -> None:
        dt = 1.0 / self.rate
        nxt = time.perf_counter()
        while not self._stop.is_set():
            with self.lock:
                for side in self.sides.values():
                    arm = side.arm
                    q_before = side.q()
                    if side.name == "left" and arm.compliant and self.person is not None:
                        hand = self.person.hand(dt)
                        if hand is not None:
                            arm.move_hand(hand)
                    arm.step(dt)
                    for j, qi, qb in zip(side.chain, side.q(), q_before):
                        j.present_position = float(qi)
                        j.present_speed = float((qi - qb) / dt)
                        if j.compliant:
                            j.goal_position = float(qi)
                    g = side.gripper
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
        with self._count_lock:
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
            return jpb.JointsState(
                ids=[jpb.JointId(uid=j.uid) for j in joints],
                states=[self.state(j, request.requested_fields) for j in joints],
                timestamp=_stamp(),
            )

    def apply(self, cmd: jpb.JointsCommand) -> bool:
        """Apply joint commands (positions in radians).  Non-finite goals are refused."""
        ok = True
        with self.lock:
            moved, toggled = set(), set()  # sides whose goals / compliance changed
            for c in cmd.commands:
                try:
                    j = self.resolve(c.id)
                except KeyError:
                    ok = False
                    continue
                side = self._side_of[j.name].name
                if c.HasField("compliant") and c.compliant.value != j.compliant:
                    j.compliant = c.compliant.value
                    toggled.add(side)
                    if not j.compliant:  # stiffening: hold where it is (as the robot does)
                        j.goal_position = j.present_position
                        moved.add(side)
                if c.HasField("goal_position"):
                    v = c.goal_position.value
                    if not np.isfinite(v):
                        ok = False
                        continue
                    if not j.compliant:
                        j.goal_position = float(v)
                        moved.add(side)
                if c.HasField("speed_limit"):
                    j.speed_limit = c.speed_limit.value
                if c.HasField("torque_limit"):
                    j.torque_limit = c.torque_limit.value
            for name in toggled:
                # the joint-level arm is compliant as a whole when its first joint is
                side = self.sides[name]
                on = side.chain[0].compliant
                began = on and not side.arm.compliant  # one demonstration per stiff -> compliant change
                side.arm.set_compliant(on)  # (the SDK sends a joint's register at a time)
                if began and name == "left" and self.person is not None:
                    self.person.begin()
            for name in moved:
                side = self.sides[name]
                goals = side.clip([j.goal_position for j in side.chain])
                for j, g in zip(side.chain, goals):
                    j.goal_position = float(g)
                side.arm.set_joint_goals(side.sign * goals)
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

    def _side(self, side, context) -> _Side:
        name = "left" if side == akpb.ArmSide.LEFT else "right" if side == akpb.ArmSide.RIGHT else None
        if name not in self.sim.sides:
            context.abort(
                grpc.StatusCode.INVALID_ARGUMENT,
                f"this simulated Reachy has no {name or 'such'} arm (it has: {', '.join(self.sim.sides)})",
            )
        return self.sim.sides[name]

    def ComputeArmFK(self, request, context):
        self.sim.count("ComputeArmFK")
        side = self._side(request.arm_position.side, context)
        q = np.array(request.arm_position.positions.positions, float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            return akpb.ArmFKSolution(success=False)
        with self.sim.lock:  # one Pinocchio/PlaCo model per arm, shared with the physics thread
            T = side.fk_pose(q)
        return akpb.ArmFKSolution(
            success=True,
            end_effector=akpb.ArmEndEffector(side=request.arm_position.side, pose=kpb.Matrix4x4(data=T.flatten().tolist())),
        )

    def ComputeArmIK(self, request, context):
        self.sim.count("ComputeArmIK")
        side = self._side(request.target.side, context)
        T = np.array(request.target.pose.data, float)
        if T.shape != (16,) or not np.all(np.isfinite(T)):
            return akpb.ArmIKSolution(success=False)
        q0 = None
        if request.HasField("q0") and len(request.q0.positions) == 7:
            q0 = np.array(request.q0.positions, float)
        with self.sim.lock:
            q, ok = side.ik(T.reshape(4, 4), q0)
        if not ok:
            return akpb.ArmIKSolution(success=False)
        return akpb.ArmIKSolution(
            success=True,
            arm_position=akpb.ArmJointPosition(
                side=request.target.side,
                positions=kpb.JointPosition(ids=[jpb.JointId(uid=j.uid) for j in side.chain], positions=q.tolist()),
            ),
        )


# --- rehearsal: what the simulated person draws (not part of the Reachy's API) -------------------
def rehearsal_handler(sim: "ReachySimServer"):
    """``Draw``: JSON ``{"trajectory": (T, 3) list or null}`` -> ``{"person": bool}``.  With a
    trajectory the simulated person draws it at the next compliant period (``Person.ask``)."""
    import json

    from . import REHEARSAL_DRAW, REHEARSAL_SERVICE

    def draw(request: dict, context) -> dict:
        sim.count("RehearsalDraw")
        with sim.lock:
            if sim.person is None:
                return {"person": False}
            if request.get("trajectory") is not None:
                traj = np.asarray(request["trajectory"], float)
                if traj.ndim != 2 or traj.shape[1] != 3 or not np.all(np.isfinite(traj)):
                    context.abort(grpc.StatusCode.INVALID_ARGUMENT, "a trajectory is a (T, 3) list of finite numbers")
                take = request.get("take")
                if take is not None and (isinstance(take, bool) or not isinstance(take, int) or take < 0):
                    context.abort(grpc.StatusCode.INVALID_ARGUMENT, "a take is an index >= 0")
                sim.person.ask(traj, take)
        return {"person": True}

    handler = grpc.unary_unary_rpc_method_handler(
        draw, request_deserializer=lambda b: json.loads(b or b"{}"), response_serializer=lambda d: json.dumps(d).encode()
    )
    return grpc.method_handlers_generic_handler(REHEARSAL_SERVICE, {REHEARSAL_DRAW: handler})


def serve(port: int = 50055, host: str = "127.0.0.1", person: Person | None = None, right_arm: bool = False) -> ReachySimServer:
    """Start a simulated Reachy and return it (call ``.stop()`` to end it)."""
    srv = ReachySimServer(port=port, host=host, person=person, right_arm=right_arm)
    srv.start()
    return srv
