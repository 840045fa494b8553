"""``reachy``: a Pollen Robotics Reachy 2021 arm through the unmodified reachy-sdk 0.7.0 (gRPC).

    cernet record --backend reachy -o host=reachy.local --letters abc --out data/
    cernet sim serve --as reachy &            # a simulated Reachy on 127.0.0.1:50055
    cernet record --backend reachy -o host=127.0.0.1 ...

- ``observe``: the SDK's ``forward_kinematics()`` of the present joint positions, translation (m,
  torso frame);
- ``command``: ``inverse_kinematics`` of the target with the home pose's orientation, chained from
  the previous solution (``q0``; the server's default seed is the elbow-90° pose), then the 7 joint
  ``goal_position``s;
- ``home``: a minimum-jerk move (the SDK's interpolation) to the authors' home pose (``reachy2021.HOME_POSE_LEFT``);
- ``set_compliant``: ``turn_off`` / ``turn_on`` of the arm;
- ``close``: ``on_close=release`` (default) ``turn_off_smoothly`` (torque ramped to 0 over
  ``release_s`` s, then compliant), ``on_close=hold`` leaves every joint stiff, holding where it
  is, whatever the moment of the stop (mid-take too).  Then the SDK's background streams are
  stopped, and one command sets every joint of the arm compliant (release) or stiff (hold),
  read back from the robot until each one is.  Safe to call twice.

The SDK keeps the robot state in a background thread fed by four gRPC streams; if one fails the
thread dies and every later joint write blocks forever (docs/reachy.md).  Here every SDK call runs in a
guard thread with a timeout and the SDK thread's liveness is checked before each one, so a lost
robot is a ``BackendError`` within ``timeout`` seconds, never a hang.

``goto`` of ``reachy_sdk.trajectory`` is not used for ``home``: it writes from a non-daemon thread
pool that would keep the process from exiting if the connection died mid-move; the same SDK
minimum-jerk interpolation is streamed through the guarded writes instead.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import replace

import numpy as np

from cernet_cli.constants import DT, WORKSPACE_ABORT
from cernet_cli.robot.backend import ArmDescription, Backend, BackendError, Features

from ..reachy2021 import REACH_ENVELOPE, TABLE_WORKSPACE, TIP_FRAME, URDF, home_pose, mirror_workspace
from .config import ReachyConfig
from .sdk import INSTALL_COMMAND

# not part of the Reachy's API: `cernet sim serve --as reachy` serves it (server.rehearsal_handler),
# a real Reachy answers UNIMPLEMENTED
REHEARSAL_SERVICE, REHEARSAL_DRAW = "cernet.rehearsal.Person", "Draw"

ARM_JOINTS = ("shoulder_pitch", "shoulder_roll", "arm_yaw", "elbow_pitch", "forearm_yaw", "wrist_pitch", "wrist_roll")

# --- the SDK's background thread: record how it died instead of printing a traceback -----------
_watched: dict[threading.Thread, "ReachyBackend | None"] = {}
_previous_hook = threading.excepthook


def _excepthook(args):
    if args.thread not in _watched:
        return _previous_hook(args)
    backend = _watched[args.thread]
    if backend is not None:
        backend._stream_error = args.exc_value


def _watch(thread: threading.Thread, backend: "ReachyBackend | None" = None) -> None:
    """Route the death of an SDK sync thread to ``backend`` (None: just silence it)."""
    global _previous_hook
    if threading.excepthook is not _excepthook:  # (re)install: test runners swap the hook
        _previous_hook = threading.excepthook
        threading.excepthook = _excepthook
    _watched[thread] = backend


class _Guard:
    """Runs SDK calls on one daemon thread and waits for them at most ``timeout`` s.

    A call that does not return in time leaves that thread stuck (it is a daemon: it does not keep
    the process alive) and the guard refuses every later call.
    """

    def __init__(self):
        self.jobs: queue.Queue = queue.Queue()
        self.stuck: str | None = None
        threading.Thread(target=self._run, name="reachy-guard", daemon=True).start()

    def _run(self):
        while True:
            job = self.jobs.get()
            if job is None:
                return
            fn, box, done = job
            try:
                box["value"] = fn()
            except BaseException as e:  # handed back to the caller
                box["error"] = e
            done.set()

    def call(self, fn, timeout: float, what: str, dead=None):
        """``fn()``, or TimeoutError after ``timeout`` s or as soon as ``dead()`` turns true."""
        if self.stuck is not None:
            raise TimeoutError(f"an earlier call ({self.stuck}) never returned")
        box, done = {}, threading.Event()
        self.jobs.put((fn, box, done))
        end = time.monotonic() + timeout
        while not done.wait(min(0.05, max(0.0, end - time.monotonic()))):
            if dead is not None and dead():
                self.stuck = what
                raise TimeoutError(f"{what} cannot complete: the SDK's state stream has stopped")
            if time.monotonic() >= end:
                self.stuck = what
                raise TimeoutError(f"{what} did not return within {timeout:g} s")
        if "error" in box:
            raise box["error"]
        return box.get("value")

    def close(self):
        if self.stuck is None:
            self.jobs.put(None)


class ReachyBackend(Backend):
    name = "reachy"
    description = "Pollen Robotics Reachy 2021 arm through reachy-sdk 0.7.0 (gRPC, port 50055)"
    features = Features(
        control_period=DT,
        can_move=True,
        can_compliant=True,
        workspace=TABLE_WORKSPACE,
        envelope=REACH_ENVELOPE,
        max_step_limit=0.05,
    )
    config_type = ReachyConfig  # the options (config.py)
    config: ReachyConfig
    requires = ("reachy_sdk", "reachy_sdk_api", "grpc", "google.protobuf", "pyquaternion", "cv2")
    extra = "reachy"
    install = INSTALL_COMMAND  # more than the extra: reachy-sdk itself with --no-deps (sdk.py)

    def __init__(self, **opts):
        super().__init__(**opts)
        self.side = self.config.arm
        self.part = "l_arm" if self.side == "left" else "r_arm"
        self.home_pose = home_pose(self.side)
        if self.side == "right":  # the right arm's table area mirrors the left one's
            self.features = replace(self.features, workspace=mirror_workspace(self.features.workspace))
        self.timeout = self.config.timeout
        self.sdk = None
        self.arm = None
        self.chain: list = []  # the 7 joints of the kinematic chain (SDK Joint objects)
        self._guard: _Guard | None = None
        self._stream_error: BaseException | None = None
        self._q: list[float] | None = None  # last IK solution (deg), the next IK's q0
        self._closed = False

    # --- the guarded SDK ----------------------------------------------------------------------
    @property
    def where(self) -> str:
        return f"{self.config.host}:{self.config.port}"

    def _lost(self, why: str) -> BackendError:
        return BackendError(
            f"lost the connection to the Reachy at {self.where} ({why}); check the robot and the network, then run again"
        )

    def _dead(self) -> bool:
        return self._stream_error is not None or not self.sdk._sync_thread.is_alive()

    def _check_alive(self) -> None:
        if self.sdk is None:
            raise BackendError("the Reachy backend is not connected (call connect() first)")
        if self._dead():
            why = _describe(self._stream_error) if self._stream_error is not None else "its state stream stopped"
            raise self._lost(why)

    def _call(self, fn, what: str, timeout: float | None = None):
        """Run ``fn`` (SDK calls) with a timeout, after checking the SDK is alive."""
        self._check_alive()
        import grpc

        try:
            return self._guard.call(fn, self.timeout if timeout is None else timeout, what, self._dead)
        except TimeoutError as e:
            why = f"{e}: {_describe(self._stream_error)}" if self._stream_error is not None else str(e)
            raise self._lost(why) from None
        except grpc.RpcError as e:
            raise self._lost(_describe(e)) from None

    # --- lifecycle ----------------------------------------------------------------------------
    def connect(self) -> None:
        if self.sdk is not None:
            return
        from .sdk import import_reachy_sdk

        rs = import_reachy_sdk()
        import grpc

        self._guard = _Guard()
        self._stream_error = None
        host, port = self.config.host, self.config.port
        try:
            sdk = self._guard.call(lambda: rs.ReachySDK(host, sdk_port=port), self.timeout + 2.0, "ReachySDK()")
        except TimeoutError:
            raise BackendError(
                f"no Reachy answered at {self.where} within {self.timeout + 2:g} s "
                "(is the robot on and the host right? a simulator: cernet sim serve --as reachy)"
            ) from None
        except grpc.RpcError as e:
            raise BackendError(
                f"cannot reach the Reachy SDK server at {self.where} ({_describe(e)}); "
                "is the robot on and the host right? (a simulator: cernet sim serve --as reachy)"
            ) from None
        _watch(sdk._sync_thread, self)
        arm = getattr(sdk, self.part, None)
        if arm is None:
            _stop_sdk(sdk)
            raise BackendError(
                f"the Reachy at {self.where} has no {self.side} arm (its joints: {', '.join(sdk.joints.keys()) or 'none'})"
            )
        self.sdk, self.arm = sdk, arm
        self.chain = list(arm.kinematics_chain.values())
        self._closed = False
        self.observe()  # one FK round trip proves the kinematics service
        self._q = self._present()
        # `cernet sim serve --as reachy`: its simulated person draws what `record` asks for
        try:
            person = self.side == "left" and self._rehearsal() is True
        except BackendError:
            person = False
        self.features = replace(self.features, can_demonstrate=person)

    def close(self) -> None:
        if self.sdk is None or self._closed:
            return
        self._closed = True
        sdk = self.sdk
        hold = self.config.on_close == "hold"
        joints = [j.name for j in self.arm.joints.values()] if self.arm is not None else []
        gone = False
        try:
            if not hold:
                r = self.config.release_s
                self._call(lambda: sdk.turn_off_smoothly(self.part, duration=r), "turn_off_smoothly", timeout=r + self.timeout)
        except BackendError:
            gone = True  # the robot is gone: nothing more can be done from here
        finally:
            _stop_sdk(sdk)
            if self._guard is not None:
                self._guard.close()
            self.sdk = self.arm = None
            self.chain = []
        # The SDK sends a joint's register at a time from its background stream, so stopping the
        # stream can drop the last ones (a stop mid-take left shoulder_pitch stiff, the rest
        # compliant).  With the stream stopped, nothing of it can come later: one command sets every
        # joint of the arm, and the robot's own state is read back until every joint says so.
        if gone:
            return
        try:
            self._settle(joints, compliant=not hold)
        except BackendError:
            if hold:  # the arm may be left limp: say so (robot.loop.session prints it)
                raise

    def _settle(self, joints: list[str], compliant: bool) -> None:
        """Set every joint in ``joints`` compliant (or stiff) in one command and read the robot's
        state back until each one is, within ``timeout`` s; a BackendError names those that are not."""
        import grpc
        from google.protobuf.wrappers_pb2 import BoolValue
        from reachy_sdk_api import joint_pb2, joint_pb2_grpc

        if not joints:
            return
        ids = [joint_pb2.JointId(name=n) for n in joints]
        command = joint_pb2.JointsCommand(
            commands=[joint_pb2.JointCommand(id=i, compliant=BoolValue(value=compliant)) for i in ids]
        )
        ask = joint_pb2.JointsStateRequest(ids=ids, requested_fields=[joint_pb2.JointField.COMPLIANT])
        end = time.monotonic() + self.timeout
        left = list(joints)
        try:
            with grpc.insecure_channel(self.where) as ch:
                stub = joint_pb2_grpc.JointServiceStub(ch)
                while True:
                    wait = max(0.05, end - time.monotonic())
                    stub.SendJointsCommands(command, timeout=wait)
                    states = stub.GetJointsState(ask, timeout=wait).states
                    left = [n for n, st in zip(joints, states) if st.compliant.value != compliant]
                    if not left or time.monotonic() >= end:
                        break
                    time.sleep(0.02)
        except grpc.RpcError as e:
            raise self._lost(f"making the arm {'compliant' if compliant else 'stiff'} on close: {_describe(e)}") from None
        if left:
            raise BackendError(
                f"the Reachy at {self.where} did not make {', '.join(left)} {'compliant' if compliant else 'stiff'} "
                f"within {self.timeout:g} s on close"
            )

    # --- motion -------------------------------------------------------------------------------
    def _present(self) -> list[float]:
        return [float(j.present_position) for j in self.chain]

    def _write_goals(self, q_deg) -> None:
        chain = self.chain

        def write():
            for j, a in zip(chain, q_deg):
                j.goal_position = float(a)

        self._call(write, "goal_position write")

    def _ik(self, pose: np.ndarray, q0) -> list[float]:
        arm = self.arm

        def solve():
            try:
                return arm.inverse_kinematics(pose, q0=list(q0))
            except ValueError:
                return None

        q = self._call(solve, "inverse_kinematics")
        if q is None:
            raise BackendError(
                f"the Reachy found no joint solution for the tip at "
                f"{np.round(pose[:3, 3], 3).tolist()} m (out of the arm's reach?)"
            )
        return [float(a) for a in q]

    def observe(self) -> np.ndarray:
        arm = self.arm
        self._check_alive()
        T = self._call(lambda: arm.forward_kinematics(), "forward_kinematics")
        return np.asarray(T, float)[:3, 3].copy()

    def command(self, target) -> None:
        try:
            x = np.asarray(target, dtype=float).reshape(3)
        except (TypeError, ValueError):
            raise BackendError(f"a tip target is 3 numbers (x, y, z in m), got {target!r}") from None
        if not np.all(np.isfinite(x)):
            raise BackendError(f"tip target {x.tolist()} is not finite")
        if np.abs(x).max() > WORKSPACE_ABORT:
            raise BackendError(
                f"tip target {np.round(x, 3).tolist()} m is out of range "
                f"(every coordinate must be within ±{WORKSPACE_ABORT} m of the torso)"
            )
        pose = self.home_pose.copy()
        pose[:3, 3] = x
        q = self._ik(pose, self._q if self._q is not None else self._present())
        step = np.abs(np.subtract(q, self._q if self._q is not None else self._present())).max()
        if step > self.config.max_joint_step:
            raise BackendError(
                f"the IK solution for {np.round(x, 3).tolist()} m moves a joint by {step:.0f}° "
                f"in one tick (limit max_joint_step={self.config.max_joint_step}°); refusing"
            )
        self._write_goals(q)
        self._q = q

    def home(self) -> None:
        """Minimum-jerk move (reachy_sdk's interpolation) to the home pose, sampled at 100 Hz."""
        from reachy_sdk.trajectory.interpolation import InterpolationMode

        sdk = self.sdk
        self._check_alive()
        if any(j.compliant for j in self.chain):
            self._call(lambda: sdk.turn_on(self.part), "turn_on")
        start = np.array(self._present())
        goal = np.array(self._ik(self.home_pose, start))
        duration = self.config.home_duration
        traj = InterpolationMode.MINIMUM_JERK(start, goal, duration)  # (an Enum of plain functions)
        t0 = time.perf_counter()
        while True:
            t = time.perf_counter() - t0
            self._write_goals(traj(min(t, duration)))
            if t >= duration:
                break
            time.sleep(0.01)
        self._q = goal.tolist()
        self.reset_clock()

    def set_compliant(self, on: bool) -> None:
        sdk = self.sdk
        self._check_alive()
        if on:
            self._call(lambda: sdk.turn_off(self.part), "turn_off")
        else:
            self._call(lambda: sdk.turn_on(self.part), "turn_on")  # holds where it is
            self._q = self._present()

    def _rehearsal(self, trajectory=None, take: int | None = None) -> bool | None:
        """Ask a simulated Reachy's person to draw ``trajectory`` next (None: only whether there is
        one), as take ``take`` of its recording.  True / False: a simulator with / without a person;
        None: a real robot (no such service)."""
        import json

        import grpc

        with grpc.insecure_channel(self.where) as ch:
            call = ch.unary_unary(
                f"/{REHEARSAL_SERVICE}/{REHEARSAL_DRAW}",
                request_serializer=lambda d: json.dumps(d).encode(),
                response_deserializer=json.loads,
            )
            try:
                ask = {"trajectory": None if trajectory is None else np.asarray(trajectory, float).tolist()}
                if take is not None:
                    ask["take"] = int(take)
                got = call(ask, timeout=self.timeout)
            except grpc.RpcError as e:
                if e.code() == grpc.StatusCode.UNIMPLEMENTED:
                    return None
                raise self._lost(_describe(e)) from None
        return bool(got.get("person"))

    def start_demonstration(self, traj, variation=None, seed=None, take=None) -> None:
        """Rehearsal only (``features.can_demonstrate``): the simulated person will draw ``traj``
        as take ``take`` of the recording, then the arm turns compliant and they take it (the
        server's person draws its own variation: ``variation`` and ``seed`` are not sent)."""
        if not self._rehearsal(traj, take):
            raise BackendError(f"the simulated Reachy at {self.where} has no simulated person any more")
        self.set_compliant(True)

    def joint_positions(self) -> dict[str, float] | None:
        if self.sdk is None:
            return None
        return {j.name: float(np.deg2rad(j.present_position)) for j in self.chain}

    @classmethod
    def simulation_server(
        cls, host, port, trajectories, variation="human", seed=0, delay=3.0, right_arm=False, physics="kinematic"
    ):
        """The simulated Reachy 2021 behind the SDK's gRPC API (``cernet sim serve --as reachy``).
        ``physics="mujoco"``: the left arm is the MuJoCo body of ``--backend mujoco`` (gravity,
        Dynamixel servo models, the table); a right arm stays kinematic."""
        from cernet_backends.sim_world import variation_gain

        from .sdk import import_reachy_sdk
        from .server import Person, ReachySimServer

        import_reachy_sdk()  # a clear message if the extra is missing
        variation_gain(variation)
        who = None if trajectories is None else Person(list(trajectories), variation=variation, seed=seed, delay=delay)
        arm = None
        if physics == "mujoco":
            from cernet_cli.robot.registry import get_backend_class

            get_backend_class("mujoco")  # a clear message if the extra is missing
            from cernet_backends.mujoco.arm import PhysicsArm

            arm = PhysicsArm()
        elif physics != "kinematic":
            raise BackendError(f"--physics {physics!r}: use kinematic or mujoco")
        return ReachySimServer(port=port, host=host, arm=arm, person=who, right_arm=right_arm)

    def arm_description(self) -> ArmDescription | None:
        """The project's Reachy 2021 left-arm model (the 3-D view draws the left arm only)."""
        return ArmDescription(URDF, TIP_FRAME) if self.side == "left" else None


def _describe(e: BaseException) -> str:
    code = getattr(e, "code", None)
    details = getattr(e, "details", None)
    if callable(code) and callable(details):
        try:
            return f"gRPC {code().name}: {details()}"
        except Exception:
            pass
    return f"{type(e).__name__}: {e}"


def _stop_sdk(sdk) -> None:
    """Stop a ReachySDK's background streams (the SDK has no close): cancel its asyncio tasks,
    so the server sees the streams end, let the cancelled tasks finish, close its channels and
    drop it from the SDK's exit flush list."""
    import asyncio

    loop = getattr(sdk._joints[0], "_loop", None) if sdk._joints else None
    thread = sdk._sync_thread
    _watch(thread, _watched.get(thread))  # its CancelledError is expected: keep it quiet
    if loop is not None and thread.is_alive():

        def cancel_all():
            for task in asyncio.all_tasks(loop):
                task.cancel()

        try:
            loop.call_soon_threadsafe(cancel_all)
        except RuntimeError:  # loop already closed
            pass
        thread.join(1.0)
    if not thread.is_alive():
        _watched.pop(thread, None)
        if loop is not None and not loop.is_closed():
            try:  # the SDK's leftover tasks: finish them quietly
                pending = asyncio.all_tasks(loop)
                for task in pending:
                    task.cancel()
                if pending:
                    loop.run_until_complete(asyncio.wait(pending, timeout=0.5))
                loop.close()
            except Exception:
                pass
    try:
        from reachy_sdk import reachy_sdk as _mod

        if sdk in _mod._open_connection:
            _mod._open_connection.remove(sdk)
    except Exception:
        pass
    try:
        sdk._grpc_channel.close()
    except Exception:
        pass
