"""``plotter``: a 2-D pen plotter running GRBL 1.1, driven over a serial port.

The robot frame's table plane (metres) is mapped onto the plotter bed (millimetres)::

    X_mm = (x - origin_x) * 1000 * scale        Y_mm = (y - origin_y) * 1000 * scale

and the height above the table onto the pen: within ``pen_threshold`` of ``table_z`` the pen is
down.  Two pen mechanisms:

* ``pen=z`` (default): a Z axis lifts the pen; ``Z_mm = (z - table_z) * 1000 * z_scale``, clamped
  to [0, z_max], 0 = pen on the paper.  The measured z comes back from the Z position.
* ``pen=m3``: a servo pen on the spindle output (``M3 S<pen_s>`` = down, ``M5`` = up); the
  measured z is ``table_z`` while the status report shows the spindle on (``A:S``), else
  ``table_z + pen_lift``.

observe() = the machine position of a ``?`` status report.  command() = one ``G1`` per tick with
the feed rate that reaches the target within a control period (capped at ``max_feed``).
set_compliant(True) switches the steppers off so that a person can move the carriage by hand:
``release=slp`` uses GRBL 1.1's ``$SLP`` (woken again by a soft reset and ``$X``), ``release=m18``
sends ``M18``/``M17`` (firmwares that have them).  Kinesthetic recording needs a plotter that
knows where its carriage is when moved by hand (closed-loop steppers or encoders reporting MPos);
a stock open-loop GRBL plotter reports the last commanded position instead, so use it for
generate/perturb only.

close() leaves the plotter safe: a move in progress is stopped by a feed hold (``!``) and a soft
reset (``0x18``), the alarm that follows is unlocked (``$X``), and the pen is lifted.

    python -m cernet_plotter.emulator      # an emulated plotter, prints its port
    cernet generate --backend plotter -o port=/dev/pts/7 -m runs/quick --letters abc
"""

from __future__ import annotations

import time

import numpy as np

from cernet_cli.constants import DT, FRAME, TABLE_Z
from cernet_cli.robot.backend import Backend, BackendError, Features

from .config import PlotterConfig
from .grbl import FEED_HOLD, GrblClient, GrblError


class PlotterBackend(Backend):
    name = "plotter"
    description = "2-D pen plotter (GRBL 1.1 G-code over serial); example third-party plugin"
    features = Features(
        control_period=DT,
        can_move=True,
        can_compliant=True,
        simulated=False,
        frame=FRAME,
        workspace=((0.15, 0.03, TABLE_Z - 0.05), (0.45, 0.33, TABLE_Z + 0.08)),
        max_step=0.02,
    )
    config_type = PlotterConfig  # the options (config.py)
    config: PlotterConfig
    requires = ("serial",)  # pyserial

    def __init__(self, **opts):
        super().__init__(**opts)
        c = self.config
        self.origin = np.array([c.origin_x, c.origin_y])
        self.scale = float(c.scale)
        self.table_z = float(c.table_z)
        self.bed = np.array([c.bed_x, c.bed_y], dtype=float)
        top = (c.z_max / 1000.0 / c.z_scale) if c.pen == "z" else float(c.pen_lift)
        hi_xy = self.origin + self.bed / 1000.0 / self.scale
        # the shared loop keeps every target on the bed and at most max_step from the pen
        self.features = Features(
            control_period=DT,
            can_move=True,
            can_compliant=True,
            simulated=False,
            frame=FRAME,
            workspace=(
                (self.origin[0], self.origin[1], self.table_z - 0.05),  # below the paper = pen down
                (hi_xy[0], hi_xy[1], self.table_z + max(top, 0.005)),
            ),
            max_step=0.02,
        )
        self.grbl: GrblClient | None = None
        self.compliant = False
        self.pen_down: bool | None = None
        self.skipped = 0  # ticks whose move was skipped (planner backlog)
        self._planner_free: int | None = None
        self._mpos: np.ndarray | None = None  # last measured machine position (mm)
        self._last_xyz: np.ndarray | None = None  # last commanded machine position (mm)

    # --- frame mapping ---------------------------------------------------------------------
    def to_machine(self, target) -> tuple[np.ndarray, bool]:
        """Robot-frame (3,) m -> plotter (X, Y, Z) mm and whether the pen is down."""
        t = np.asarray(target, dtype=float).reshape(3)
        xy = (t[:2] - self.origin) * 1000.0 * self.scale
        xy = np.clip(xy, 0.0, self.bed)
        h = t[2] - self.table_z
        down = bool(h <= self.config.pen_threshold)
        if self.config.pen == "z":
            z = 0.0 if down else float(np.clip(h * 1000.0 * self.config.z_scale, 0.0, self.config.z_max))
        else:
            z = 0.0
        return np.array([xy[0], xy[1], z]), down

    def to_robot(self, mpos, spindle_on: bool = False) -> np.ndarray:
        """Plotter machine position (mm) -> robot-frame (3,) m."""
        x, y, z = (float(v) for v in mpos)
        xy = self.origin + np.array([x, y]) / 1000.0 / self.scale
        if self.config.pen == "z":
            zr = self.table_z + z / 1000.0 / self.config.z_scale
        else:
            zr = self.table_z if spindle_on else self.table_z + self.config.pen_lift
        return np.array([xy[0], xy[1], zr])

    # --- lifecycle ---------------------------------------------------------------------------
    def _need(self) -> GrblClient:
        if self.grbl is None:
            raise BackendError("plotter backend is not connected (use it as `with backend:` or call connect())")
        return self.grbl

    def connect(self) -> None:
        port = self.config.port
        if not port:
            raise BackendError(
                "the plotter needs its serial port: -o port=/dev/ttyUSB0 "
                "(or start an emulated one: python -m cernet_plotter.emulator)"
            )
        try:
            self.grbl = GrblClient(port, int(self.config.baud), float(self.config.timeout))
            self.grbl.reset()  # known state; prints the banner
            alarm = any("'$X' to unlock" in m for m in self.grbl.take_messages())
            st = self.grbl.status()
            if alarm or st.state.startswith("Alarm"):
                if not self.config.unlock:
                    raise BackendError(
                        "the plotter is in alarm state; check it and unlock it ($X), or connect with -o unlock=true"
                    )
                self.grbl.send("$X")
            self.grbl.clear_alarms()
            self.grbl.send("G21")  # millimetres
            self.grbl.send("G90")  # absolute
            self.grbl.send("G94")  # feed in mm/min
            self._pen(False)
            self.compliant = False
        except GrblError as e:
            self._drop()
            raise BackendError(f"plotter on {port}: {e}") from None
        except BaseException:
            self._drop()
            raise

    def _drop(self) -> None:
        if self.grbl is not None:
            self.grbl.close()
            self.grbl = None

    def close(self) -> None:
        """Stop any motion, lift the pen, close the port.  Safe to call twice."""
        g = self.grbl
        if g is None:
            return
        try:
            st = g.status(timeout=1.0)
            if st.state in ("Run", "Jog") or st.state.startswith("Hold"):
                g.realtime(FEED_HOLD)  # decelerate to a stop
                time.sleep(0.05)
                g.reset()  # flush the planner (ALARM:3 likely)
                g.take_messages()
                g.send("$X")
                g.clear_alarms()
            if st.state != "Sleep":  # a sleeping plotter is already safe
                if st.state.startswith("Alarm"):
                    g.send("$X")
                    g.clear_alarms()
                self._pen(False)
                g.wait_idle(timeout=5.0)
        except GrblError:
            pass  # best effort; the port closes anyway
        finally:
            self._drop()

    def home(self) -> None:
        """Lift the pen and wait until the plotter is still (there is no fixed home pose)."""
        g = self._need()
        try:
            if self.compliant:
                self.set_compliant(False)
            self._pen(False)
            g.wait_idle(timeout=10.0)
        except GrblError as e:
            raise BackendError(f"plotter: {e}") from None

    # --- sensing and acting ------------------------------------------------------------------
    def observe(self) -> np.ndarray:
        g = self._need()
        try:
            st = g.status()
            g.raise_alarm()
        except GrblError as e:
            raise BackendError(f"plotter: {e}") from None
        self._planner_free = st.planner_free
        self._mpos = np.asarray(st.mpos, dtype=float)
        return self.to_robot(st.mpos, "S" in st.accessories)

    def command(self, target) -> None:
        g = self._need()
        if self.compliant:
            raise BackendError("the plotter's motors are off; stiffen it (set_compliant(False)) before commanding it")
        xyz, down = self.to_machine(target)
        if self._planner_free is not None and 15 - self._planner_free > int(self.config.max_queue):
            self.skipped += 1  # it is behind: do not queue more
            return
        try:
            if self.config.pen == "m3" and down != self.pen_down:
                self._pen(down)
            here = self._mpos if self._mpos is not None else self._last_xyz
            dist = float(np.linalg.norm(xyz - here)) if here is not None else 0.0
            feed = float(np.clip(dist / self.features.control_period * 60.0, 100.0, float(self.config.max_feed)))
            g.send(f"G1 X{xyz[0]:.3f} Y{xyz[1]:.3f} Z{xyz[2]:.3f} F{feed:.0f}")
            self._last_xyz = xyz
            self.pen_down = down
        except GrblError as e:
            raise BackendError(f"plotter: {e}") from None

    def _pen(self, down: bool) -> None:
        g = self._need()
        if self.config.pen == "m3":
            g.send(f"M3 S{int(self.config.pen_s)}" if down else "M5")
        elif not down:
            g.send(f"G0 Z{float(self.config.z_max):.3f}")
        self.pen_down = down
        self._last_xyz = None

    def set_compliant(self, on: bool) -> None:
        """Steppers off (a person moves the carriage) or on again, holding where it was left."""
        g = self._need()
        try:
            if on and not self.compliant:
                g.wait_idle(timeout=10.0)
                g.send("$SLP" if self.config.release == "slp" else "M18")
                self.compliant = True
            elif not on and self.compliant:
                if self.config.release == "slp":
                    g.reset()  # the only way out of sleep
                    g.take_messages()
                    g.send("$X")
                    g.clear_alarms()
                    for line in ("G21", "G90", "G94"):
                        g.send(line)
                else:
                    g.send("M17")
                self.compliant = False
                self._last_xyz = None
                self.pen_down = None
        except GrblError as e:
            raise BackendError(f"plotter: {e}") from None
