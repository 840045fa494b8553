"""DynamixelBackend: an arm of X-series Dynamixel servos (Protocol 2.0), over serial or CAN.

The arm is a URDF plus a joint map (see ``config.py``); FK and IK come from Pinocchio/PlaCo
through ``cernet_backends.kinematics.ArmKinematics``.  One tick = one read of every present
position (serial: one sync read) and one write of every goal position (serial: one sync write).

Torque policy:
- ``connect`` changes no torque: it checks every servo answers, is in position mode, and sets
  each goal to the present position so that turning torque on never makes the arm jump;
- ``command`` turns torque on if it is off (goal = present first), then streams goals;
- ``set_compliant(True)`` turns torque off (kinesthetic teaching), ``False`` back on, holding;
- ``close`` (also on error and Ctrl-C, through the context manager) with ``on_close=release``
  (default) stops the arm where it is, lowers the position P gain to 0 over ``release_s``
  seconds so a gravity-loaded arm sinks slowly instead of dropping, turns torque off and
  restores the gain; with ``on_close=hold`` it stops the arm and leaves it holding its pose.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from cernet_cli.constants import DT
from cernet_cli.robot.backend import Backend, BackendError, Features
from cernet_cli.robot.safety import check_limits

from . import protocol as P
from .config import ArmConfig, DynamixelConfig, load_config
from .transport import CanTransport, LinkError, SerialTransport, ServoError, Transport


class DynamixelBackend(Backend):
    name = "dynamixel"
    description = (
        "Dynamixel X-series arm (Protocol 2.0) over serial (dynamixel-sdk) or CAN "
        "(CAN2DYNAMIXEL bridge, python-can); arm = URDF + joint map TOML"
    )
    # hard limits (robot.safety): no joint map, option or --max-step goes beyond them
    features = Features(
        control_period=DT, can_move=True, can_compliant=True, envelope=((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), max_step_limit=0.05
    )
    config_type = DynamixelConfig  # the options (config.py)
    config: DynamixelConfig
    extra = "dynamixel"
    requires = ("placo", "pinocchio")  # the arm's FK/IK
    variants = {"serial": ("dynamixel_sdk",), "can": ("can",)}  # per transport

    def __init__(self, **opts):
        super().__init__(**opts)
        self.cfg: ArmConfig = load_config(self.config.config)  # the joint map
        ws = self.cfg.workspace or type(self).features.workspace
        step = type(self).features.max_step if self.cfg.max_step is None else self.cfg.max_step
        try:  # a joint map cannot switch the limits off
            check_limits(ws, step, type(self).features, where=self.cfg.path.name)
        except ValueError as e:
            raise BackendError(str(e)) from None
        self.features = replace(type(self).features, workspace=ws, max_step=step)
        self.kin = None
        self.transport: Transport | None = None
        self.emulator = None  # (chain, server) when emulate=true
        self._q: np.ndarray | None = None  # last measured joint angles (rad)
        self._q_goal: np.ndarray | None = None  # last commanded joint angles (rad)
        self._torque = False
        self.lower = self.cfg.lower
        self.upper = self.cfg.upper

    # --- lifecycle -------------------------------------------------------------------------------
    def _make_transport(self) -> Transport:
        c, label = self.config, self.cfg.label
        if c.transport == "serial":
            return SerialTransport(
                c.port,
                c.baudrate or self.cfg.baudrate,
                timeout=c.timeout_ms / 1000.0 if c.timeout_ms else 0.0,
                label=label,
                retries=c.retries,
            )
        return CanTransport(
            c.can_interface, c.can_channel, c.can_bitrate, timeout=(c.timeout_ms or 20.0) / 1000.0, label=label, retries=c.retries
        )

    def _start_emulator(self) -> None:
        from .emulator import CanServer, PtyServer, ServoChain

        home = {j.id: j.direction * (j.home or 0.0) + j.zero_offset for j in self.cfg.joints}
        chain = ServoChain(self.cfg.ids, positions=home)
        if self.config.transport == "serial":
            server = PtyServer(chain).start()
            self.reconfigure(port=server.port)
        else:
            self.reconfigure(can_interface="virtual", can_channel=f"cernet-dxl-emulator-{id(chain)}")
            server = CanServer(chain, "virtual", self.config.can_channel).start()
        self.emulator = (chain, server)

    def connect(self) -> None:
        from cernet_backends.kinematics import ArmKinematics

        cfg = self.cfg
        self.kin = ArmKinematics(cfg.urdf, cfg.tip_frame, joints=cfg.names)
        # never command beyond the joint map's limits nor the URDF's
        self.lower = np.maximum(cfg.lower, self.kin.lower)
        self.upper = np.minimum(cfg.upper, self.kin.upper)
        if self.config.emulate and self.emulator is None:
            self._start_emulator()
        t = self._make_transport()
        t.open()
        self.transport = t
        try:
            t.ping(cfg.ids)
            torque = []
            for j in cfg.joints:
                mode = t.read(j.id, P.ADDR_OPERATING_MODE, 1)
                on = bool(t.read(j.id, P.ADDR_TORQUE_ENABLE, 1))
                if mode not in (P.OPERATING_MODE_POSITION, P.OPERATING_MODE_EXTENDED_POSITION):
                    if on:
                        raise BackendError(
                            f"{cfg.label(j.id)} is in operating mode {mode}, not position "
                            f"control (3), with torque on; turn its torque off so cernet can set it"
                        )
                    t.write(j.id, P.ADDR_OPERATING_MODE, 1, P.OPERATING_MODE_POSITION)
                torque.append(on)
            self._read_q()
            self._hold_here()  # goal = present: enabling torque never jumps
            self._torque = all(torque)
            self._q_goal = self._q.copy() if self._torque else None
        except BaseException:
            self.transport = None
            t.close()
            raise

    def _need(self) -> Transport:
        if self.transport is None:
            raise BackendError("dynamixel backend is not connected (call connect() first)")
        return self.transport

    # --- joints <-> ticks ------------------------------------------------------------------------
    def _read_q(self) -> np.ndarray:
        ticks = self._need().read_positions(self.cfg.ids)
        self._q = np.array([j.from_ticks(ticks[j.id]) for j in self.cfg.joints])
        return self._q

    def _write_q(self, q: np.ndarray) -> None:
        q = np.clip(q, self.lower, self.upper)  # the joint map's limits, always
        self._need().write_goals({j.id: j.to_ticks(float(qi)) for j, qi in zip(self.cfg.joints, q)})
        self._q_goal = q

    def _hold_here(self) -> None:
        """Goal = present position, unclipped ticks (an arm moved beyond a limit stays put)."""
        ticks = self._need().read_positions(self.cfg.ids)
        self._need().write_goals({i: ticks[i] for i in self.cfg.ids})
        self._q = np.array([j.from_ticks(ticks[j.id]) for j in self.cfg.joints])

    def _torque_on(self) -> None:
        self._hold_here()
        self._need().set_torque(self.cfg.ids, True)
        self._torque = True
        self._q_goal = np.clip(self._q, self.lower, self.upper)

    # --- Backend API -----------------------------------------------------------------------------
    def observe(self) -> np.ndarray:
        return self.kin.fk(self._read_q())

    def command(self, target: np.ndarray) -> None:
        if not self._torque:
            self._torque_on()
        q0 = self._q_goal if self._q_goal is not None else self._q
        q = self.kin.ik(
            q0,
            np.asarray(target, dtype=float),
            max_joint_step=self.config.max_joint_step,
            iters=self.config.ik_iters,
        )
        self._write_q(q)

    def set_compliant(self, on: bool) -> None:
        if on:
            self._need().set_torque(self.cfg.ids, False)
            self._torque = False
            self._q_goal = None
        else:
            self._torque_on()

    def home(self) -> None:
        """Move smoothly (minimum jerk, bounded joint speed) to the joint map's home_deg pose."""
        if all(j.home is None for j in self.cfg.joints):
            return
        if not self._torque:
            self._torque_on()
        q_start = self._read_q().copy()
        q_home = np.array([q if j.home is None else j.home for j, q in zip(self.cfg.joints, q_start)])
        q_home = np.clip(q_home, self.lower, self.upper)
        n = max(1, int(np.ceil(np.max(np.abs(q_home - q_start)) / (0.5 * self.config.max_joint_step))))
        self.reset_clock()
        for k in range(1, n + 1):
            s = k / n
            s = 10 * s**3 - 15 * s**4 + 6 * s**5
            self._write_q(q_start + s * (q_home - q_start))
            self.tick()
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            if np.max(np.abs(self._read_q() - q_home)) < 0.02:
                break
            time.sleep(self.features.control_period)

    def joint_positions(self) -> dict[str, float] | None:
        return None if self._q is None else dict(zip(self.cfg.names, map(float, self._q)))

    def close(self) -> None:
        t, self.transport = self.transport, None
        lost = None
        try:
            if t is not None:
                try:
                    self._leave_safe(t)
                except LinkError as e:  # nothing reaches the servos any more
                    lost = e
        finally:
            if t is not None:
                t.close()
            if self.emulator is not None:
                self.emulator[1].stop()
                self.emulator = None
        if lost is not None:
            raise BackendError(
                f"could not release or hold the arm: {lost}; the servos keep their last "
                f"state (cut their power if they hold torque)"
            )

    def _leave_safe(self, t: Transport) -> None:
        """Stop where it is; then hold, or sink gently and turn torque off.  Never raises.

        A servo that does not answer is skipped from then on, so a dead one costs one timeout."""
        ids = self.cfg.ids
        dead: set[int] = set()

        def each(fn, only=None):
            for i in ids if only is None else only:
                if i in dead:
                    continue
                try:
                    fn(i)
                except ServoError as e:
                    if e.kind in ("timeout", "missing"):
                        dead.add(i)
                except LinkError:
                    raise
                except BackendError:
                    pass

        t.unlock()
        try:
            t.write_goals(t.read_positions(ids))
        except ServoError as e:  # a lost servo: stop and release the others
            if e.kind in ("timeout", "missing"):
                dead.add(e.dxl_id)
            each(lambda i: t.write(i, P.ADDR_GOAL_POSITION, 4, t.read(i, P.ADDR_PRESENT_POSITION, 4)))
        except LinkError:
            raise
        except BackendError:
            pass
        if self.config.on_close == "hold" or not self._torque:
            if not self._torque:
                each(lambda i: t.write(i, P.ADDR_TORQUE_ENABLE, 1, 0))
            return
        gains: dict[int, int] = {}
        try:
            each(lambda i: gains.__setitem__(i, t.read(i, P.ADDR_POSITION_P_GAIN, 2)))
            steps = 5
            for k in range(1, steps + 1):
                each(lambda i: t.write(i, P.ADDR_POSITION_P_GAIN, 2, int(gains[i] * (1 - k / steps))), list(gains))
                time.sleep(self.config.release_s / steps)
        finally:
            each(lambda i: t.write(i, P.ADDR_TORQUE_ENABLE, 1, 0))
            each(lambda i: t.write(i, P.ADDR_POSITION_P_GAIN, 2, gains[i]), list(gains))
            self._torque = False
