"""The Rerun logger: one ``step()`` per control tick (see the package docstring for entity paths)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cernet_cli.readers import fields, is_kind, settings, short
from cernet_cli.viz.arm import ArmModel
from cernet_cli.viz.blueprint import DEFAULT_WINDOW, WORLD, WORLD_FRAME, camera_for, default_blueprint
from cernet_cli.viz.sinks import (
    APP_ID,
    SERVE_MEMORY_LIMIT,
    Sink,
    VizError,
    _listening,
    analytics_off,
    has_display,
    parse_sink,
)
from cernet_cli.viz.style import (
    ARM,
    AXES,
    DISTURBED,
    FUTURE,
    HISTORY,
    JOINT,
    LAYER_COLORS,
    OBSERVED,
    PAST,
    PREDICTED,
    TABLE,
    TRUTH,
)

FORCE_SCALE = 0.01  # m of arrow per newton of an external force (world/forces)


@dataclass(frozen=True)
class VizConfig:
    """What a logger shows besides its steps: the ``classes`` (names of C's entries), the arm
    (``arm_urdf``, ``tip_frame``), the clock (``dt`` s per step of a simulated clock; None: the wall
    clock), the session's ``title``, whether to send the default ``blueprint``, and the ``console``
    (anything with a ``print``) that says where a served stream is.  Checked once when built: a
    value of the wrong kind is a ``VizError`` naming the field."""

    classes: list[str] | None = None
    arm_urdf: str | Path | None = None
    tip_frame: str | None = None
    dt: float | None = None
    title: str | None = None
    blueprint: bool = True
    console: Any = None

    def __post_init__(self) -> None:
        where = "VizConfig"
        if self.classes is not None:
            if isinstance(self.classes, (str, bytes)) or not isinstance(self.classes, Sequence):
                raise VizError(f"{where}: classes must be a list of class names or None, got {short(self.classes)}")
            object.__setattr__(self, "classes", [str(c) for c in self.classes])
        if self.arm_urdf is not None and not isinstance(self.arm_urdf, (str, Path)):
            raise VizError(f"{where}: arm_urdf must be a path or None, got {short(self.arm_urdf)}")
        named = {k: getattr(self, k) for k in ("tip_frame", "title") if getattr(self, k) is not None}
        fields(
            {**named, "blueprint": self.blueprint},
            where,
            {"tip_frame": ("str", None), "title": ("str", None), "blueprint": "bool"},
            VizError,
        )
        if self.dt is not None:
            if not is_kind("number", self.dt) or self.dt <= 0:
                raise VizError(f"{where}: dt must be a positive number of seconds per step or None, got {short(self.dt)}")
            object.__setattr__(self, "dt", float(self.dt))
        if self.console is not None and not callable(getattr(self.console, "print", None)):
            raise VizError(
                f"{where}: console must be None or have a print method (a rich Console), got {type(self.console).__name__}"
            )


def viz_config(config: VizConfig | None) -> VizConfig:
    """``config``, or the defaults for None; anything else (a dict of fields) is a TypeError."""
    return settings(config, VizConfig, "config")


def _array(v, name: str, shape: tuple) -> np.ndarray:
    """``v`` as float64 of ``shape``: (3,) a point, (-1, 3) points (empty allowed), (-1,) a vector."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise VizError(f"Frame: {name} must be numbers, got {short(v)}") from None
    if shape == (3,) and a.size == 3:
        return a.reshape(3)
    if shape == (-1, 3) and (a.size == 0 or (a.ndim == 2 and a.shape[1] == 3)):
        return a.reshape(-1, 3)
    if shape == (-1,) and a.ndim <= 1:
        return a.reshape(-1)
    what = {(3,): "a point (x, y, z)", (-1, 3): "points of shape (n, 3)", (-1,): "a vector (n,)"}[shape]
    raise VizError(f"Frame: {name} must be {what}, got shape {a.shape}")


_ARRAYS = {"observed": (3,), "predicted": (3,), "future": (-1, 3), "past": (-1, 3), "layer_errors": (-1,), "class_vector": (-1,)}


@dataclass(frozen=True)
class Frame:
    """One control step for ``Viz.step`` (every field optional; metres, torso frame): the
    ``observed`` and ``predicted`` tip (3,), the ``future`` and ``past`` paths (n, 3),
    ``layer_errors`` (N,), the ``class_vector`` (K,), the running ``top`` classes (indices into the
    logger's classes, or names; best first) and the ``confidence`` (past-reconstruction MSE),
    whether a ``disturbance`` is on, the ``joints`` (name -> rad) and the ``forces`` [(point (3,),
    force (3,) N)] acting on the arm (a push).  Array-likes are taken as float64 arrays and their
    shapes checked once, when built: a wrong one is a ``VizError`` naming the field."""

    observed: np.ndarray | None = None
    predicted: np.ndarray | None = None
    future: np.ndarray | None = None
    past: np.ndarray | None = None
    layer_errors: np.ndarray | None = None
    class_vector: np.ndarray | None = None
    top: list[int | str] | None = None
    confidence: float | None = None
    disturbance: bool | None = None
    joints: dict[str, float] | None = None
    forces: list[tuple[np.ndarray, np.ndarray]] | None = None

    def __post_init__(self) -> None:
        for name, shape in _ARRAYS.items():
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _array(getattr(self, name), name, shape))
        if self.top is not None:
            top = list(self.top)
            if not all(isinstance(k, (int, np.integer, str)) and not isinstance(k, bool) for k in top):
                raise VizError(f"Frame: top must be class indices or names, got {short(self.top)}")
            object.__setattr__(self, "top", top)
        if self.confidence is not None:
            if not isinstance(self.confidence, (int, float, np.number)) or isinstance(self.confidence, bool):
                raise VizError(f"Frame: confidence must be a number, got {short(self.confidence)}")
            object.__setattr__(self, "confidence", float(self.confidence))
        if self.disturbance is not None:
            if not isinstance(self.disturbance, (bool, np.bool_)):
                raise VizError(f"Frame: disturbance must be true, false or None, got {short(self.disturbance)}")
            object.__setattr__(self, "disturbance", bool(self.disturbance))
        if self.joints is not None and not isinstance(self.joints, dict):
            raise VizError(f"Frame: joints must be a dict of joint name -> rad, got {short(self.joints)}")
        if self.forces is not None:
            try:
                forces = [(_array(p, "forces", (3,)), _array(f, "forces", (3,))) for p, f in self.forces]
            except (TypeError, ValueError) as e:
                raise VizError(
                    str(e) if isinstance(e, VizError) else f"Frame: forces must be (point, force) pairs, got {short(self.forces)}"
                ) from None
            object.__setattr__(self, "forces", forces)


def _frame(frame: Frame) -> Frame:
    """``frame`` itself; anything else (a dict of fields) is a TypeError."""
    if not isinstance(frame, Frame):
        raise TypeError(f"step takes a Frame, got {type(frame).__name__}")
    return frame


# --- the no-op logger ---------------------------------------------------------------------
class Viz:
    """The logger interface; this base class does nothing (``--rerun off``)."""

    enabled = False
    sink = Sink("off")

    def begin(self, label: str, mode: str = "", truth=None, note: str = "") -> None:
        """A new letter or trial starts: its paths restart, ``truth`` (T, 3) is drawn."""

    def step(self, t: int | None, frame: Frame) -> None:
        """Log one control step ``t`` (None: the session's step count), its values a ``Frame``;
        ``forces`` are drawn as arrows (1 cm per newton)."""
        _frame(frame)  # what the logger takes, refused here too

    def text(self, message: str, level: str = "INFO") -> None:
        """A line in the session log."""

    def set_arm(self, urdf, tip_frame: str | None = None) -> None:
        """Show this arm description (URDF) and its joints from now on."""

    def set_clock(self, dt: float | None, simulated: bool = True) -> None:
        """What the ``time`` timeline means: ``simulated`` runs count ``dt`` seconds per step (the
        simulator's own time), real-time ones the wall clock since the logger opened."""

    def replay(
        self, label: str, observed, class_vector=None, confidence=None, mode: str = "", truth=None, dt: float = 0.05
    ) -> None:
        """A whole finished trial at once (batched recognition): observed (T, 3), C (T, K),
        MSE (T,), logged as columns on the same timelines, cheaper than T calls to step()."""

    @property
    def has_arm(self) -> bool:
        return False

    def close(self) -> None:
        """Flush and close the sink."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


NULL = Viz()


# --- the Rerun logger ----------------------------------------------------------------------
class RerunViz(Viz):
    enabled = True

    def __init__(self, sink: Sink, app: str = APP_ID, config: VizConfig | None = None):
        import rerun as rr

        cfg = viz_config(config)
        classes, dt, console = cfg.classes, cfg.dt, cfg.console

        self.rr, self.sink, self.console = rr, sink, console
        self.dt = None if dt is None else float(dt)  # seconds per step of a simulated clock; None: wall clock
        self.simulated = dt is not None
        self.realtime = False  # a robot's wall clock: the viewer opens on `time`
        self.rec = None
        self.classes = classes  # checked (a list of str) by VizConfig
        # the blueprint goes out with the first letter, once its length (the plots' window), the
        # clock (which timeline) and where the letter is (the camera) are known
        self._bp_pending = bool(cfg.blueprint)
        if sink.kind == "spawn" and not has_display():
            raise VizError(
                "--rerun spawn needs a display, and there is none here (no DISPLAY or WAYLAND_DISPLAY): "
                "the viewer would get no window and the data would be lost. Use --rerun save:FILE.rrd "
                "and open it with `rerun FILE.rrd`, or --rerun serve and connect a viewer from elsewhere."
            )
        if sink.kind == "connect" and not _listening(sink.target):
            raise VizError(
                f"--rerun connect: no Rerun viewer is listening at {sink.target}; start one with "
                f"`rerun` (it listens on port 9876), or use --rerun save:FILE.rrd"
            )
        if sink.kind == "save" and not Path(sink.target).parent.is_dir():  # a mistyped folder: said, never created
            raise VizError(f"--rerun save:{sink.target}: the folder {Path(sink.target).parent} does not exist; create it first")
        analytics_off()  # a machine that never ran Rerun gets its analytics off (docs/rerun.md)
        # the sink is attached straight away: a stream with no sink buffers without bound
        rec = rr.RecordingStream(app, make_default=False, make_thread_default=False)
        self.rec = rec
        self.url = None
        try:
            if sink.kind == "save":
                rec.save(Path(sink.target))
            elif sink.kind == "spawn":
                rec.spawn(memory_limit="25%")
            elif sink.kind == "connect":
                rec.connect_grpc(sink.target)
            elif sink.kind == "serve":
                self.url = self._serve(rr, rec, sink, console)
        except VizError:
            raise
        except Exception as e:
            rec.disconnect()
            raise VizError(f"--rerun {sink}: {e}") from None
        self.t0 = time.perf_counter()
        self.n = 0  # the `step` timeline: every step of the session
        self.arm = None
        self._tf_fixed = None
        self._layers = None
        self._disturbed = False
        self._forces_shown = False
        self._C = None
        self._letter = None  # (label, first step) of the letter being logged
        self._table = False
        self._reset_paths()
        self._static(cfg.title)
        if cfg.arm_urdf:
            self.set_arm(cfg.arm_urdf, cfg.tip_frame)

    @staticmethod
    def _serve(rr, rec, sink: Sink, console) -> str:
        """A gRPC server on loopback (``serve:PORT``), or on the host the spec names
        (``serve:0.0.0.0:PORT``: every interface, unauthenticated, said so); a port in use is refused first."""
        from cernet_cli.viz.sinks import SERVE_HOST, check_port_free, serve_address

        host, port = serve_address(sink)
        check_port_free(host, port, f"--rerun {sink}")
        server = rr.GrpcServerSink(bind_ip=host, port=port, server_memory_limit=SERVE_MEMORY_LIMIT)
        rec.set_sinks(server)
        url = server.uri
        if console is not None:
            console.print(f"rerun: serving on {url} (connect a viewer: rerun --connect {url})")
            if host not in (SERVE_HOST, "localhost", "::1"):
                console.print(
                    f"[yellow]rerun: listening on {host}, not only this machine: anyone who can reach it "
                    f"on port {port} can read the stream (there is no authentication)[/]"
                )
        return url

    # static styling and names, logged once
    def _static(self, title):
        rr, rec = self.rr, self.rec
        rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # the robot's base frame, z up
        for a in AXES:
            rec.log(
                f"tip/{a}", rr.SeriesLines(colors=[OBSERVED, PREDICTED], names=[f"{a} observed", f"{a} predicted"]), static=True
            )
        rec.log(
            "world/paths",
            rr.LineStrips3D.from_fields(colors=[OBSERVED, PREDICTED], radii=[0.002, 0.0015]),
            rr.Points3D.from_fields(colors=[OBSERVED, PREDICTED], radii=[0.006]),
            static=True,
        )
        for path, color, radius in (
            ("world/future", FUTURE, 0.0015),
            ("world/past", PAST, 0.0015),
            ("world/truth", TRUTH, 0.0015),
        ):
            rec.log(path, rr.LineStrips3D.from_fields(colors=[color], radii=[radius]), static=True)
        rec.log("world/disturbed", rr.Points3D.from_fields(colors=[DISTURBED], radii=[0.004]), static=True)
        rec.log("perturb/active", rr.SeriesLines(colors=[DISTURBED], names=["disturbance"]), static=True)
        rec.log("class/confidence", rr.SeriesLines(colors=[PAST], names=["past-reconstruction MSE"]), static=True)
        if self.classes:
            rec.log("class/C", rr.SeriesLines(names=self.classes), static=True)
            rec.log("class/names", rr.TextDocument("\n".join(f"{i}: {c}" for i, c in enumerate(self.classes))), static=True)
        if title:
            self._time()
            rec.log("log", rr.TextLog(title, level="INFO"))

    @property
    def has_arm(self) -> bool:
        return self.arm is not None

    def set_arm(self, urdf, tip_frame=None):
        urdf = Path(urdf)
        if not urdf.is_file():
            raise VizError(f"arm description {urdf} not found")
        self.arm = arm = ArmModel(urdf, tip_frame)
        rr, rec = self.rr, self.rec
        rec.log_file_from_path(urdf, static=True)
        # the URDF's frames form their own tree (root: its base link); hang it under the world
        # frame, or the 3-D view cannot place the arm and the paths together
        rec.log(f"{WORLD}/arm", rr.Transform3D(parent_frame=WORLD_FRAME, child_frame=arm.root), static=True)
        for link, ends in arm.links().items():  # each link drawn in its own frame
            rec.log(
                f"{WORLD}/arm/{link}",
                rr.CoordinateFrame(link),
                rr.LineStrips3D([[np.zeros(3), e] for e in ends], colors=[ARM], radii=[0.008]),
                rr.Points3D([np.zeros(3)], colors=[JOINT], radii=[0.011]),
                static=True,
            )

    def set_clock(self, dt: float | None, simulated: bool = True) -> None:
        self.dt = None if dt is None else float(dt)
        self.simulated = bool(simulated) and self.dt is not None
        self.realtime = not simulated

    def _reset_paths(self):
        self._obs = np.empty((HISTORY, 3))
        self._pred = np.empty((HISTORY, 3))
        self._n_obs = self._n_pred = 0
        self._dist = []

    @staticmethod
    def _push(buf, n, x):
        if n == len(buf):
            buf[:-1] = buf[1:]
            n -= 1
        buf[n] = x
        return n + 1

    def _clock(self, n):
        """Seconds on the ``time`` timeline at step ``n``: simulated time, or the wall clock."""
        return n * self.dt if self.simulated else time.perf_counter() - self.t0

    def _time(self):
        self.rec.set_time("step", sequence=self.n)
        self.rec.set_time("time", duration=self._clock(self.n))

    def _blueprint(self, window=None, box=None):
        """Send the default blueprint (once): plots ``window`` steps wide, the camera on ``box``."""
        if not self._bp_pending:
            return
        self._bp_pending = False
        eye = camera_for(*box) if box is not None else None
        bp = default_blueprint(
            len(self.classes) if self.classes else None,
            window=window or DEFAULT_WINDOW,
            timeline="time" if self.realtime else "step",
            dt=self.dt,
            eye=eye,
        )
        self.rec.send_blueprint(bp, make_active=True, make_default=True)

    def _table_under(self, r):
        """A table under the first letter drawn (its lowest point is the pen on the paper)."""
        if self._table or not len(r):
            return
        self._table = True
        lo, hi = r.min(0), r.max(0)
        pad = 0.12
        self.rec.log(
            f"{WORLD}/table",
            self.rr.Boxes3D(
                mins=[[lo[0] - pad, lo[1] - pad, lo[2] - 0.008]],
                sizes=[[hi[0] - lo[0] + 2 * pad, hi[1] - lo[1] + 2 * pad, 0.005]],
                colors=[TABLE],
                fill_mode="solid",
            ),
            static=True,
        )

    def _end_letter(self):
        """Mark the last step of the letter being logged: the line to click in the session log to
        see the whole letter (the plots show the steps up to the cursor)."""
        if self._letter is None:
            return
        label, first = self._letter
        self._letter = None
        if self.n <= first:
            return
        rr, rec = self.rr, self.rec
        rec.set_time("step", sequence=self.n - 1)
        rec.set_time("time", duration=self._clock(self.n - 1))
        rec.log("log", rr.TextLog(f"end {label} (steps {first}-{self.n - 1})", level="INFO"))

    # --- the interface ---------------------------------------------------------------------
    def text(self, message: str, level: str = "INFO") -> None:
        self._time()
        self.rec.log("log", self.rr.TextLog(message, level=level))

    def begin(self, label: str, mode: str = "", truth=None, note: str = "") -> None:
        rr, rec = self.rr, self.rec
        self._end_letter()
        r = None if truth is None else np.asarray(truth, dtype=np.float32).reshape(-1, 3)
        if r is not None:
            self._table_under(r)
        self._blueprint(window=None if r is None else len(r), box=None if r is None or not len(r) else (r.min(0), r.max(0)))
        self._reset_paths()
        self._disturbed = False
        self._C = None
        self._time()
        self._letter = (str(label), self.n)
        what = " ".join(p for p in (str(label), f"({mode})" if mode else "", note) if p)
        rec.log("log", rr.TextLog(f"start {what}", level="INFO"))
        for path in ("world/future", "world/past", "world/disturbed"):
            rec.log(path, rr.Clear(recursive=False))
        if r is not None:
            rec.log("world/truth", rr.LineStrips3D([r]))
        else:
            rec.log("world/truth", rr.Clear(recursive=False))

    def step(self, t: int | None, frame: Frame) -> None:
        f = _frame(frame)  # its values arrays of their shapes already (Frame checks them once)
        o, p, future, past, layer_errors = f.observed, f.predicted, f.future, f.past, f.layer_errors
        class_vector, top, confidence, disturbance = f.class_vector, f.top, f.confidence, f.disturbance
        rr, rec = self.rr, self.rec
        if self._bp_pending:
            self._blueprint()
        self._time()
        if o is not None:
            self._n_obs = self._push(self._obs, self._n_obs, o)
        if p is not None:
            self._n_pred = self._push(self._pred, self._n_pred, p)
        if o is not None or p is not None:
            both = np.stack([o if o is not None else np.full(3, np.nan), p if p is not None else np.full(3, np.nan)], 1)
            for a, v in zip(AXES, both if p is not None else both[:, :1]):
                rec.log(f"tip/{a}", rr.Scalars(v))
            # one entity for the 3-D paths and the tip now: fewer log calls per step
            strips = [self._obs[: self._n_obs] if o is not None else np.empty((0, 3))]
            if p is not None:
                strips.append(self._pred[: self._n_pred])
            rec.log("world/paths", rr.LineStrips3D(strips), rr.Points3D(both.T if p is not None else o[None]))
        if future is not None and len(future):
            rec.log("world/future", rr.LineStrips3D([future]))
        if past is not None and len(past):
            rec.log("world/past", rr.LineStrips3D([past]))
        out = float(np.linalg.norm(p - o)) if o is not None and p is not None else None
        if layer_errors is not None or out is not None:
            e = [] if layer_errors is None else layer_errors.tolist()
            if self._layers != len(e):
                self._layers = len(e)
                names = ["output |predicted - observed| (m)"] + [
                    f"layer {n} |e|" + (" (bottom)" if n == 0 and len(e) > 1 else " (top)" if n == len(e) - 1 and n else "")
                    for n in range(len(e))
                ]
                rec.log("error/prediction", rr.SeriesLines(names=names, colors=[PREDICTED] + LAYER_COLORS[: len(e)]), static=True)
            rec.log("error/prediction", rr.Scalars([np.nan if out is None else out] + e))
        if class_vector is not None:
            c = class_vector
            rec.log("class/C", rr.Scalars(c))  # every step: the plot shows C as it was, no ramps
            if self._C is None or not np.array_equal(c, self._C):  # the bar chart only when C changes
                rec.log("class/vector", rr.BarChart(c.astype(np.float32), color=PAST))
                if top is None and confidence is None:  # a given C (generation): say which class it is
                    order = np.argsort(-c)
                    rec.log(
                        "class/top",
                        rr.TextLog(
                            f"t={self.n if t is None else t}  C given: top-1 {self._name(int(order[0]))}"
                            + (f"  top-2 {self._name(int(order[1]))}" if len(c) > 1 and c[order[1]] > 0 else ""),
                            level="INFO",
                        ),
                    )
                self._C = c.copy()
        if confidence is not None:
            rec.log("class/confidence", rr.Scalars(confidence))
        if top is not None or confidence is not None:
            parts = [f"t={self.n if t is None else t}"]
            if top is not None:
                names = [self._name(k) for k in top[:2]]
                parts.append(f"top-1 {names[0]}")
                if len(names) > 1:
                    parts.append(f"top-2 {names[1]}")
            if confidence is not None:
                parts.append(f"MSE {confidence:.3g}")
            rec.log("class/top", rr.TextLog("  ".join(parts), level="INFO"))
        if disturbance is not None:
            d = disturbance
            rec.log("perturb/active", rr.Scalars(1.0 if d else 0.0))
            if d and o is not None:  # the disturbed part of the path, in red
                self._dist.append(o)
                rec.log("world/disturbed", rr.Points3D(np.array(self._dist)))
            if d != self._disturbed:
                rec.log("log", rr.TextLog("disturbance on" if d else "disturbance off", level="WARN" if d else "INFO"))
                self._disturbed = d
        if f.joints:
            self._log_joints(f.joints)
        if f.forces is not None:
            self._log_forces(f.forces)
        self.n += 1

    def replay(
        self, label: str, observed, class_vector=None, confidence=None, mode: str = "", truth=None, dt: float = 0.05
    ) -> None:
        rr, rec = self.rr, self.rec
        obs = np.asarray(observed, dtype=np.float64).reshape(-1, 3)
        T = len(obs)
        if self.dt is None:  # a batch of finished trials: their own clock
            self.set_clock(dt, simulated=True)
        if self._bp_pending and truth is None:
            self._blueprint(window=T, box=(obs.min(0), obs.max(0)) if T else None)
        self.begin(label, mode, truth=truth)
        idx = [
            rr.TimeColumn("step", sequence=np.arange(self.n, self.n + T)),
            rr.TimeColumn("time", duration=[self._clock(n) for n in range(self.n, self.n + T)]),
        ]
        for i, a in enumerate(AXES):
            rec.send_columns(f"tip/{a}", indexes=idx, columns=rr.Scalars.columns(scalars=obs[:, i]))
        texts = []
        if class_vector is not None:
            C = np.asarray(class_vector, dtype=np.float64).reshape(T, -1)
            rec.send_columns("class/C", indexes=idx, columns=rr.Scalars.columns(scalars=C))
            order = np.argsort(-C, axis=1)
            texts = [
                f"t={t}  top-1 {self._name(int(order[t, 0]))}"
                + (f"  top-2 {self._name(int(order[t, 1]))}" if C.shape[1] > 1 else "")
                for t in range(T)
            ]
        if confidence is not None:
            m = np.asarray(confidence, dtype=np.float64).reshape(T)
            rec.send_columns("class/confidence", indexes=idx, columns=rr.Scalars.columns(scalars=m))
            texts = [f"{s}  MSE {v:.3g}" for s, v in zip(texts, m)] if texts else [f"t={t}  MSE {v:.3g}" for t, v in enumerate(m)]
        if texts:
            rec.send_columns("class/top", indexes=idx, columns=rr.TextLog.columns(text=texts, level=["INFO"] * len(texts)))
        self.n += T - 1  # the last step: the 3-D path and the bar chart now
        self._time()
        rec.log("world/paths", rr.LineStrips3D([obs[-HISTORY:]]), rr.Points3D(obs[-1:]))
        if class_vector is not None:
            rec.log("class/vector", rr.BarChart(C[-1].astype(np.float32), color=PAST))
            self._C = C[-1].copy()
        self.n += 1

    def _name(self, k) -> str:
        if isinstance(k, (int, np.integer)) and self.classes is not None:
            return self.classes[int(k)]
        return str(k)

    def _log_forces(self, forces: list) -> None:
        """``world/forces``: one arrow per external force, 1 cm per newton (cleared when none)."""
        rr, rec = self.rr, self.rec
        if not forces:
            if self._forces_shown:
                rec.log("world/forces", rr.Clear(recursive=False))
                self._forces_shown = False
            return
        pts = np.array([p for p, _ in forces])  # (3,) each, checked by Frame
        vec = np.array([f for _, f in forces]) * FORCE_SCALE
        rec.log(
            "world/forces",
            rr.Arrows3D(origins=pts, vectors=vec, colors=[DISTURBED], labels=[f"{np.linalg.norm(f):.1f} N" for _, f in forces]),
        )
        self._forces_shown = True

    def _log_joints(self, joints: dict):
        rr, rec = self.rr, self.rec
        if self.arm is None:
            rec.log("arm/joints", rr.Scalars(np.array(list(joints.values()), dtype=np.float64)))
            return
        arm = self.arm
        tr, qs, par, ch = arm.transforms(joints)
        n = len(par)
        if self._tf_fixed is None or arm.prismatic:  # frames (and fixed translations) converted once
            self._tf_fixed = list(rr.Transform3D.columns(translation=tr, parent_frame=par, child_frame=ch))
        rec.send_columns(
            "transforms",
            indexes=[
                rr.TimeColumn("step", sequence=np.full(n, self.n)),
                rr.TimeColumn("time", duration=np.full(n, self._clock(self.n))),
            ],
            columns=self._tf_fixed + list(rr.Transform3D.columns(quaternion=qs)),
        )

    def close(self) -> None:
        rec = getattr(self, "rec", None)
        if rec is None:
            return
        failed = None
        try:
            self._end_letter()
            self._blueprint()
            rec.flush()
        except Exception as e:  # noqa: BLE001 -- the writer died (a full disk): said, results kept
            failed = str(e).splitlines()[0] if str(e) else type(e).__name__
        finally:
            if self.sink.kind in ("save", "connect", "spawn"):
                try:
                    rec.disconnect()
                except Exception as e:  # noqa: BLE001
                    failed = failed or str(e).splitlines()[0]
            self.rec = None
        if failed:
            self._failed(failed)
        elif self.console is not None and self.sink.kind == "save":
            self.console.print(f"rerun: wrote {self.sink.target} ({self.n} steps; view it with `rerun {self.sink.target}`)")

    def _failed(self, why: str) -> None:
        from cernet_cli.viz.sinks import late_error

        if self.sink.kind != "save":
            late_error(f"--rerun {self.sink}: the stream failed ({why}); the run's own results are kept")
            return
        path = Path(self.sink.target)
        import shutil

        free = shutil.disk_usage(path.parent).free if path.parent.exists() else None
        path.unlink(missing_ok=True)  # a cut-off recording is not left behind as if it were whole
        full = " (the disk is full)" if free is not None and free < 1 << 20 else ""
        late_error(
            f"--rerun save:{path}: the recording could not be written{full}: {why}; the partial file was "
            "removed, the run's own results are kept"
        )

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def open_viz(spec: "str | Sink | None" = "off", app: str = APP_ID, config: VizConfig | None = None) -> Viz:
    """A logger for ``spec`` (see the module docstring).  ``off`` returns a no-op logger.
    ``config``: what it shows (a ``VizConfig``; None: its defaults), refused when it is not one,
    also for ``off``."""
    cfg = viz_config(config)
    sink = parse_sink(spec)
    if sink.kind == "off":
        return NULL
    return RerunViz(sink, app=app, config=cfg)
