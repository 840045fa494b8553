"""Live visualisation in Rerun: what the paper's figures show, streamed while the arm moves.

One small logger that every live loop calls once per step, independent of robots and models:

    viz = open_viz("save:runs/gen.rrd", classes=mem.classes, arm_urdf=URDF, dt=0.05)
    viz.begin("a", mode="closed loop")                 # a new letter / trial
    for t in range(T):
        viz.step(observed=x_obs, predicted=x_pred, future=fut, layer_errors=e,
                 class_vector=C, top=["a", "d"], confidence=mse, disturbance=False,
                 joints=backend.joint_positions())
    viz.close()                                        # flushes

Sinks (``--rerun`` on every live command):

``off``            (default) a no-op logger: no recording stream exists, nothing accumulates.
``save:PATH``      write an .rrd file (open it later with ``rerun PATH``), default blueprint included.
``spawn``          start a local viewer; needs a display, and without one this is an error (Rerun
                   itself would start a viewer with no window and silently drop the data).
``connect[:URL]``  stream to a running viewer (default ``rerun+http://127.0.0.1:9876/proxy``);
                   an error at once when nothing listens there.
``serve[:PORT]``   serve the stream over gRPC from this process (memory bounded by
                   ``SERVE_MEMORY_LIMIT``, oldest data dropped first); connect a viewer with
                   ``rerun --connect rerun+http://HOST:PORT/proxy``.

Timelines: ``step`` (sequence, counting every logged step of the session) and ``time``
(duration, seconds since the logger opened).  Entity paths:

    tip/{x,y,z}                        Scalars [observed, predicted], metres (torso frame)
    world/paths                        LineStrips3D [observed, predicted]: the paths of the current letter
                                       so far, and Points3D: the observed (and predicted) tip now
    world/disturbed                    Points3D, the observed tip during the disturbance window (red)
    world/future                       LineStrips3D, the prediction of the next steps under the current C
    world/past                         LineStrips3D, the past reconstruction over the inference window
    world/reference                    LineStrips3D, the training trajectory of the letter (if given)
    world/arm                          LineStrips3D, the arm as a stick figure (FK of the joints)
    transforms                         Transform3D per joint (parent/child frames of the URDF)
    <robot name>                       the arm description itself (log_file_from_path of the URDF)
    arm/joints                         Scalars, joint angles (rad), when there is no arm description
    error/prediction                   Scalars [|predicted - observed| (m), |e^n| of every layer n = 0
                                       (bottom) .. N-1 (the network's units)]
    class/C                            Scalars, the class vector over time (one series per class)
    class/vector                       BarChart, the class vector now (class names in class/names)
    class/confidence                   Scalars, past-reconstruction MSE (lower = more confident)
    class/top                          TextLog, running Top-1 / Top-2 and the confidence
    perturb/active                     Scalars, 1 inside the disturbance window, else 0
    log                                TextLog, letters / trials / modes as they start
"""

from __future__ import annotations

import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

import numpy as np

APP_ID = "cernet"
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
DEFAULT_SERVE_PORT = 9876
SERVE_MEMORY_LIMIT = "512MiB"
HISTORY = 1000                       # at most this many points of path per letter in the 3-D strips
SINK_HELP = "off | save:PATH.rrd | spawn | connect[:URL] | serve[:PORT]"

AXES = ("x", "y", "z")
OBSERVED = (40, 120, 255)            # blue, as the paper's observed lines
PREDICTED = (255, 140, 0)            # orange
FUTURE = (60, 200, 90)
PAST = (170, 90, 220)
REFERENCE = (150, 150, 150)
DISTURBED = (230, 30, 30)
ARM = (200, 200, 210)
LAYER_COLORS = [(220, 60, 60), (60, 160, 60), (60, 60, 220), (200, 160, 0), (0, 170, 170), (170, 0, 170)] * 4


class VizError(ValueError):
    """A --rerun value that cannot work here (bad spec, no display, no viewer listening)."""


# --- sink specs -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Sink:
    kind: str                        # off | save | spawn | connect | serve
    target: str | None = None        # path, URL or port

    def __str__(self) -> str:
        return self.kind if self.target is None else f"{self.kind}:{self.target}"


def parse_sink(spec: "str | Sink | None") -> Sink:
    """``off``, ``save:PATH``, ``spawn``, ``connect[:URL]``, ``serve[:PORT]`` -> a Sink."""
    if isinstance(spec, Sink):
        return spec
    s = "" if spec is None else str(spec).strip()
    kind, _, arg = s.partition(":")
    kind, arg = kind.lower(), arg.strip()
    if kind in ("", "off", "none", "no", "false"):
        return Sink("off")
    if kind == "save":
        if not arg:
            raise VizError("--rerun save needs a file: save:runs/session.rrd")
        return Sink("save", arg)
    if kind == "spawn":
        if arg:
            raise VizError("--rerun spawn takes no argument")
        return Sink("spawn")
    if kind == "connect":
        url = arg or DEFAULT_CONNECT_URL
        if "://" not in url:                         # connect:HOST:PORT
            url = f"rerun+http://{url}/proxy"
        return Sink("connect", url)
    if kind == "serve":
        if arg and not (arg.isdigit() and 0 < int(arg) < 65536):
            raise VizError(f"--rerun serve:{arg}: the port must be a number 1-65535")
        return Sink("serve", arg or str(DEFAULT_SERVE_PORT))
    raise VizError(f"--rerun {s!r}: use one of {SINK_HELP}")


def has_display() -> bool:
    """Whether a native viewer window could open here (what ``rr.spawn()`` needs)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True                                      # macOS / Windows always have a desktop session


def _listening(url: str, timeout: float = 0.5) -> bool:
    u = urlparse(url)
    host, port = u.hostname or "127.0.0.1", u.port or 9876
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


# --- the no-op logger ---------------------------------------------------------------------
class Viz:
    """The logger interface; this base class does nothing (``--rerun off``)."""

    enabled = False
    sink = Sink("off")

    def begin(self, label: str, mode: str = "", reference=None, note: str = "") -> None:
        """A new letter or trial starts: its paths restart, ``reference`` (T, 3) is drawn."""

    def step(self, t: int | None = None, *, observed=None, predicted=None, future=None, past=None,
             layer_errors=None, class_vector=None, top=None, confidence=None, disturbance: bool | None = None,
             joints: dict | None = None) -> None:
        """Log one control step (every argument optional; metres, torso frame)."""

    def text(self, message: str, level: str = "INFO") -> None:
        """A line in the session log."""

    def set_arm(self, urdf, tip_frame: str | None = None) -> None:
        """Show this arm description (URDF) and its joints from now on."""

    def replay(self, label: str, observed, class_vector=None, confidence=None, mode: str = "",
               reference=None, dt: float = 0.05) -> None:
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


def open_viz(spec: "str | Sink | None" = "off", app: str = APP_ID, classes=None, arm_urdf=None,
             tip_frame: str | None = None, dt: float | None = None, title: str | None = None,
             blueprint: bool = True, console=None) -> Viz:
    """A logger for ``spec`` (see the module docstring).  ``off`` returns a no-op logger."""
    sink = parse_sink(spec)
    if sink.kind == "off":
        return NULL
    return RerunViz(sink, app=app, classes=classes, arm_urdf=arm_urdf, tip_frame=tip_frame, dt=dt,
                    title=title, blueprint=blueprint, console=console)


# --- the default blueprint -----------------------------------------------------------------
def default_blueprint(n_classes: int | None = None):
    """One view that reads like the paper's figures: the arm and the paths in 3-D, x/y/z of the tip
    observed vs predicted over time, the per-layer prediction errors, and the class vector."""
    import rerun.blueprint as rrb
    tip = [rrb.TimeSeriesView(origin=f"tip/{a}", name=f"tip {a} (m): observed vs predicted") for a in AXES]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/", contents="/**", name="arm and tip paths (3-D)"),
                rrb.Horizontal(
                    rrb.BarChartView(origin="class/vector", name="class vector C (now)"),
                    rrb.TextLogView(origin="class/top", name="Top-1 / Top-2, confidence"),
                    column_shares=[3, 2]),
                row_shares=[3, 2]),
            rrb.Vertical(
                *tip,
                rrb.TimeSeriesView(origin="error", contents=["/error/**", "/perturb/**"],
                                   name="prediction error per layer, disturbance"),
                rrb.TimeSeriesView(origin="class", contents=["/class/C", "/class/confidence"],
                                   name="class vector C and past-reconstruction MSE"),
                rrb.TextLogView(origin="log", name="session"),
                row_shares=[2, 2, 2, 2, 2, 1]),
            column_shares=[3, 2]),
        collapse_panels=True,
    )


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


# --- the Rerun logger ----------------------------------------------------------------------
class RerunViz(Viz):
    enabled = True

    def __init__(self, sink: Sink, app: str = APP_ID, classes=None, arm_urdf=None, tip_frame=None, dt=None,
                 title=None, blueprint: bool = True, console=None):
        import rerun as rr
        self.rr, self.sink, self.dt, self.console = rr, sink, dt, console
        self.rec = None
        self.classes = [str(c) for c in classes] if classes is not None else None
        self.bp = default_blueprint(len(self.classes) if self.classes else None) if blueprint else None
        if sink.kind == "spawn" and not has_display():
            raise VizError("--rerun spawn needs a display, and there is none here (no DISPLAY or WAYLAND_DISPLAY): "
                           "the viewer would get no window and the data would be lost. Use --rerun save:FILE.rrd "
                           "and open it with `rerun FILE.rrd`, or --rerun serve and connect a viewer from elsewhere.")
        if sink.kind == "connect" and not _listening(sink.target):
            raise VizError(f"--rerun connect: no Rerun viewer is listening at {sink.target}; start one with "
                           f"`rerun` (it listens on port 9876), or use --rerun save:FILE.rrd")
        # the sink is attached straight away: a stream with no sink buffers without bound
        rec = rr.RecordingStream(app, make_default=False, make_thread_default=False)
        self.rec = rec
        self.url = None
        try:
            if sink.kind == "save":
                path = Path(sink.target)
                path.parent.mkdir(parents=True, exist_ok=True)
                rec.save(path, default_blueprint=self.bp)
            elif sink.kind == "spawn":
                rec.spawn(memory_limit="25%", default_blueprint=self.bp)
            elif sink.kind == "connect":
                rec.connect_grpc(sink.target, default_blueprint=self.bp)
            elif sink.kind == "serve":
                self.url = rec.serve_grpc(grpc_port=int(sink.target), default_blueprint=self.bp,
                                          server_memory_limit=SERVE_MEMORY_LIMIT)
                if console is not None:
                    console.print(f"rerun: serving on {self.url} (connect a viewer: rerun --connect {self.url})")
        except VizError:
            raise
        except Exception as e:
            rec.disconnect()
            raise VizError(f"--rerun {sink}: {e}") from None
        self.t0 = time.perf_counter()
        self.n = 0                                   # the `step` timeline: every step of the session
        self.arm = None
        self._tf_fixed = None
        self._layers = None
        self._disturbed = False
        self._C = None
        self._reset_paths()
        self._static(title)
        if arm_urdf:
            self.set_arm(arm_urdf, tip_frame)

    # static styling and names, logged once
    def _static(self, title):
        rr, rec = self.rr, self.rec
        for a in AXES:
            rec.log(f"tip/{a}", rr.SeriesLines(colors=[OBSERVED, PREDICTED], names=[f"{a} observed", f"{a} predicted"]),
                    static=True)
        rec.log("world/paths", rr.LineStrips3D.from_fields(colors=[OBSERVED, PREDICTED], radii=[0.002, 0.0015]),
                rr.Points3D.from_fields(colors=[OBSERVED, PREDICTED], radii=[0.006]), static=True)
        for path, color, radius in (("world/future", FUTURE, 0.0015), ("world/past", PAST, 0.0015),
                                    ("world/reference", REFERENCE, 0.0015), ("world/arm", ARM, 0.01)):
            rec.log(path, rr.LineStrips3D.from_fields(colors=[color], radii=[radius]), static=True)
        rec.log("world/disturbed", rr.Points3D.from_fields(colors=[DISTURBED], radii=[0.004]), static=True)
        rec.log("perturb/active", rr.SeriesLines(colors=[DISTURBED], names=["disturbance"]), static=True)
        rec.log("class/confidence", rr.SeriesLines(colors=[PAST], names=["past-reconstruction MSE"]), static=True)
        if self.classes:
            rec.log("class/C", rr.SeriesLines(names=self.classes), static=True)
            rec.log("class/names", rr.TextDocument("\n".join(f"{i}: {c}" for i, c in enumerate(self.classes))),
                    static=True)
        if title:
            self._time()
            rec.log("log", rr.TextLog(title))

    @property
    def has_arm(self) -> bool:
        return self.arm is not None

    def set_arm(self, urdf, tip_frame=None):
        urdf = Path(urdf)
        if not urdf.is_file():
            raise VizError(f"arm description {urdf} not found")
        self.arm = ArmModel(urdf, tip_frame)
        self.rec.log_file_from_path(urdf, static=True)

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

    def _time(self):
        self.rec.set_time("step", sequence=self.n)
        self.rec.set_time("time", duration=time.perf_counter() - self.t0)

    # --- the interface ---------------------------------------------------------------------
    def text(self, message: str, level: str = "INFO") -> None:
        self._time()
        self.rec.log("log", self.rr.TextLog(message, level=level))

    def begin(self, label: str, mode: str = "", reference=None, note: str = "") -> None:
        rr, rec = self.rr, self.rec
        self._reset_paths()
        self._disturbed = False
        self._C = None
        self._time()
        what = " ".join(p for p in (str(label), f"({mode})" if mode else "", note) if p)
        rec.log("log", rr.TextLog(f"start {what}"))
        for path in ("world/future", "world/past", "world/disturbed"):
            rec.log(path, rr.Clear(recursive=False))
        if reference is not None:
            r = np.asarray(reference, dtype=np.float32).reshape(-1, 3)
            rec.log("world/reference", rr.LineStrips3D([r]))
        else:
            rec.log("world/reference", rr.Clear(recursive=False))

    def step(self, t: int | None = None, *, observed=None, predicted=None, future=None, past=None,
             layer_errors=None, class_vector=None, top=None, confidence=None, disturbance: bool | None = None,
             joints: dict | None = None) -> None:
        rr, rec = self.rr, self.rec
        self._time()
        o = p = None
        if observed is not None:
            o = np.asarray(observed, dtype=np.float64).reshape(3)
            self._n_obs = self._push(self._obs, self._n_obs, o)
        if predicted is not None:
            p = np.asarray(predicted, dtype=np.float64).reshape(3)
            self._n_pred = self._push(self._pred, self._n_pred, p)
        if o is not None or p is not None:
            both = np.stack([o if o is not None else np.full(3, np.nan), p if p is not None else np.full(3, np.nan)], 1)
            for a, v in zip(AXES, both if p is not None else both[:, :1]):
                rec.log(f"tip/{a}", rr.Scalars(v))
            # one entity for the 3-D paths and the tip now: fewer log calls per step
            strips = [self._obs[:self._n_obs] if o is not None else np.empty((0, 3))]
            if p is not None:
                strips.append(self._pred[:self._n_pred])
            rec.log("world/paths", rr.LineStrips3D(strips), rr.Points3D(both.T if p is not None else o[None]))
        if future is not None and len(future):
            rec.log("world/future", rr.LineStrips3D([np.asarray(future, dtype=np.float64).reshape(-1, 3)]))
        if past is not None and len(past):
            rec.log("world/past", rr.LineStrips3D([np.asarray(past, dtype=np.float64).reshape(-1, 3)]))
        out = float(np.linalg.norm(p - o)) if o is not None and p is not None else None
        if layer_errors is not None or out is not None:
            e = [] if layer_errors is None else np.asarray(layer_errors, dtype=np.float64).reshape(-1).tolist()
            if self._layers != len(e):
                self._layers = len(e)
                names = ["output |predicted - observed| (m)"] + [
                    f"layer {n} |e|" + (" (bottom)" if n == 0 and len(e) > 1 else " (top)" if n == len(e) - 1 and n else "")
                    for n in range(len(e))]
                rec.log("error/prediction", rr.SeriesLines(names=names, colors=[PREDICTED] + LAYER_COLORS[:len(e)]),
                        static=True)
            rec.log("error/prediction", rr.Scalars([np.nan if out is None else out] + e))
        if class_vector is not None:
            c = np.asarray(class_vector, dtype=np.float64).reshape(-1)
            if self._C is None or not np.array_equal(c, self._C):       # a fixed C (generation) is logged once
                rec.log("class/C", rr.Scalars(c))
                rec.log("class/vector", rr.BarChart(c.astype(np.float32), color=PAST))
                self._C = c.copy()
        if confidence is not None:
            rec.log("class/confidence", rr.Scalars(float(confidence)))
        if top is not None or confidence is not None:
            parts = [f"t={self.n if t is None else t}"]
            if top is not None:
                names = [self._name(k) for k in list(top)[:2]]
                parts.append(f"top-1 {names[0]}")
                if len(names) > 1:
                    parts.append(f"top-2 {names[1]}")
            if confidence is not None:
                parts.append(f"MSE {float(confidence):.3g}")
            rec.log("class/top", rr.TextLog("  ".join(parts)))
        if disturbance is not None:
            d = bool(disturbance)
            rec.log("perturb/active", rr.Scalars(1.0 if d else 0.0))
            if d and o is not None:                 # the disturbed part of the path, in red
                self._dist.append(o)
                rec.log("world/disturbed", rr.Points3D(np.array(self._dist)))
            if d != self._disturbed:
                rec.log("log", rr.TextLog("disturbance on" if d else "disturbance off", level="WARN" if d else "INFO"))
                self._disturbed = d
        if joints:
            self._log_joints(joints)
        self.n += 1

    def replay(self, label: str, observed, class_vector=None, confidence=None, mode: str = "",
               reference=None, dt: float = 0.05) -> None:
        rr, rec = self.rr, self.rec
        self.begin(label, mode, reference=reference)
        obs = np.asarray(observed, dtype=np.float64).reshape(-1, 3)
        T = len(obs)
        idx = [rr.TimeColumn("step", sequence=np.arange(self.n, self.n + T)),
               rr.TimeColumn("time", duration=(time.perf_counter() - self.t0) + dt * np.arange(T))]
        for i, a in enumerate(AXES):
            rec.send_columns(f"tip/{a}", indexes=idx, columns=rr.Scalars.columns(scalars=obs[:, i]))
        texts = []
        if class_vector is not None:
            C = np.asarray(class_vector, dtype=np.float64).reshape(T, -1)
            rec.send_columns("class/C", indexes=idx, columns=rr.Scalars.columns(scalars=C))
            order = np.argsort(-C, axis=1)
            texts = [f"t={t}  top-1 {self._name(int(order[t, 0]))}" + (f"  top-2 {self._name(int(order[t, 1]))}" if C.shape[1] > 1 else "")
                     for t in range(T)]
        if confidence is not None:
            m = np.asarray(confidence, dtype=np.float64).reshape(T)
            rec.send_columns("class/confidence", indexes=idx, columns=rr.Scalars.columns(scalars=m))
            texts = [f"{s}  MSE {v:.3g}" for s, v in zip(texts, m)] if texts else [f"t={t}  MSE {v:.3g}" for t, v in enumerate(m)]
        if texts:
            rec.send_columns("class/top", indexes=idx, columns=rr.TextLog.columns(text=texts))
        self.n += T - 1                                 # the last step: the 3-D path and the bar chart now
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

    def _log_joints(self, joints: dict):
        rr, rec = self.rr, self.rec
        if self.arm is None:
            rec.log("arm/joints", rr.Scalars(np.array(list(joints.values()), dtype=np.float64)))
            return
        arm = self.arm
        tr, qs, par, ch = arm.transforms(joints)
        n = len(par)
        if self._tf_fixed is None or arm.prismatic:      # frames (and fixed translations) converted once
            self._tf_fixed = list(rr.Transform3D.columns(translation=tr, parent_frame=par, child_frame=ch))
        rec.send_columns("transforms",
                         indexes=[rr.TimeColumn("step", sequence=np.full(n, self.n)),
                                  rr.TimeColumn("time", duration=np.full(n, time.perf_counter() - self.t0))],
                         columns=self._tf_fixed + list(rr.Transform3D.columns(quaternion=qs)))
        pts = arm.stick(joints)
        if pts is not None:
            rec.log("world/arm", rr.LineStrips3D([pts]))

    def close(self) -> None:
        rec = getattr(self, "rec", None)
        if rec is None:
            return
        try:
            rec.flush()
        finally:
            if self.sink.kind in ("save", "connect", "spawn"):
                rec.disconnect()
            self.rec = None
        if self.console is not None and self.sink.kind == "save":
            self.console.print(f"rerun: wrote {self.sink.target} ({self.n} steps; view it with `rerun {self.sink.target}`)")

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


# --- hooks for the live loops ------------------------------------------------------------
def chain(*fns):
    """One callback calling every non-None one in turn (a progress bar and the viz hook)."""
    fns = [f for f in fns if f is not None]

    def call(*args):
        for f in fns:
            f(*args)
    return call


def find_arm(backend) -> tuple[Path, str | None] | None:
    """(URDF, tip frame) of a connected backend, when it has one (sim, Dynamixel; Reachy -> the
    built-in Reachy 2021 arm when its joint names match)."""
    for kin in (getattr(backend, "kin", None), getattr(getattr(backend, "arm", None), "kin", None)):
        if kin is not None and getattr(kin, "urdf_path", None):
            return Path(kin.urdf_path), getattr(kin, "tip_frame", None)
    try:
        q = backend.joint_positions()
    except Exception:
        q = None
    if q:
        try:
            from cernet_backends.sim.arm import JOINTS, TIP_FRAME, URDF
        except Exception:
            return None
        if set(q) <= set(JOINTS):
            return Path(URDF), TIP_FRAME
    return None


def _joints(backend):
    if backend is None:
        return None
    try:
        return backend.joint_positions()
    except Exception:
        return None


class LoopViz:
    """Adapts the live loops' callbacks to a Viz (record, generate, perturb).

    ``on_step`` matches ``generation.generate(on_step=...)`` (label, t, record), ``on_record_step``
    and ``on_letter`` match ``recording.record``; ``on_run`` matches ``generation.perturb``.
    ``horizon`` steps of future prediction are drawn every ``future_every`` steps.
    ``reference`` (a Dataset) draws each letter's training trajectory.
    """

    def __init__(self, viz: Viz, backend=None, reference=None, perturbation=None, horizon: int = 20,
                 future_every: int = 10, mode: str = ""):
        self.viz, self.backend, self.reference = viz, backend, reference
        self.perturbation = perturbation
        self.horizon, self.future_every = int(horizon), max(1, int(future_every))
        self.mode = mode
        self._active = None                            # the perturbation of the current run
        self._label = None
        self._arm_checked = False

    def _arm(self):
        if not self._arm_checked and self.backend is not None and not self.viz.has_arm:
            self._arm_checked = True
            a = find_arm(self.backend)
            if a is not None:
                self.viz.set_arm(*a)

    def _ref(self, label):
        ds = self.reference
        if ds is None or label not in getattr(ds, "classes", ()):
            return None
        return ds.trajectories[ds.classes.index(label)]

    def on_run(self, mode: str, perturbed: bool) -> None:
        self.mode = f"{mode}, {'perturbed' if perturbed else 'unperturbed'}"
        self._active = self.perturbation if perturbed else None
        self._label = None

    def on_letter(self, letter: str, k: int = 0, reference=None) -> None:
        self._arm()
        self.viz.begin(letter, self.mode or "record", reference=self._ref(letter) if reference is None else reference,
                       note=f"#{k + 1}" if k else "")

    def on_record_step(self, t: int, x) -> None:
        self.viz.step(t, observed=x, joints=_joints(self.backend))

    def on_infer_step(self, t: int, r) -> None:
        """``inference.recognise_live(on_step=...)``: (t, StepResult)."""
        self.viz.step(t, observed=getattr(r, "observed", None), future=getattr(r, "future", None),
                      past=getattr(r, "past", None), class_vector=r.C, top=r.top, confidence=r.mse,
                      joints=_joints(self.backend))

    def on_step(self, label: str, t: int, rec: dict) -> None:
        if label != self._label or t == 0:
            self._arm()
            self._label = label
            self.viz.begin(label, self.mode, reference=self._ref(label))
        st = rec.get("stepper")
        fut = None
        if st is not None and self.horizon and t % self.future_every == 0:
            fut = st.future(self.horizon)[0]
        p = self._active
        self.viz.step(t, observed=rec.get("observed"), predicted=rec.get("prediction"), future=fut,
                      layer_errors=rec.get("layer_error"),
                      class_vector=None if st is None else st.C[0].cpu().numpy(),
                      disturbance=None if p is None else p.active(t), joints=_joints(self.backend))


# --- a still picture of a saved recording, for where no viewer runs ---------------------------
def _read_rrd(path):
    from rerun.chunk import RrdReader
    rows: dict[tuple[str, str], list] = {}
    static: dict[tuple[str, str], object] = {}
    for c in RrdReader(path).stream().to_chunks():
        rb = c.to_record_batch()
        names = rb.schema.names
        steps = rb.column("step").to_pylist() if "step" in names else None
        for n in names:
            if ":" not in n:
                continue
            vals = rb.column(n).to_pylist()
            if c.is_static:
                static[(c.entity_path, n)] = vals[-1]
            elif steps is not None:
                rows.setdefault((c.entity_path, n), []).extend((s, v) for s, v in zip(steps, vals) if v is not None)
    for k in rows:
        rows[k].sort(key=lambda r: r[0])
    return rows, static


def preview(rrd, png, title: str | None = None) -> Path:
    """Render a saved recording as one matplotlib figure laid out like the default blueprint:
    the 3-D paths and the arm at the last step, x/y/z observed vs predicted, the per-layer errors
    with the disturbance window shaded, and the class vector at the end."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows, static = _read_rrd(rrd)

    def series(entity, comp="Scalars:scalars"):
        r = rows.get((entity, comp), [])
        if not r:
            return np.array([]), np.empty((0, 0))
        w = max(len(v) for _, v in r)
        return (np.array([s for s, _ in r]),
                np.array([list(v) + [np.nan] * (w - len(v)) for _, v in r], dtype=float))

    def last(entity, comp):
        r = rows.get((entity, comp), [])
        return r[-1][1] if r else None

    fig = plt.figure(figsize=(15, 8.5))
    gs = fig.add_gridspec(4, 2, width_ratios=[1.1, 1.4], hspace=0.45, wspace=0.15)
    ax3 = fig.add_subplot(gs[:3, 0], projection="3d")
    paths = last("/world/paths", "LineStrips3D:strips") or []
    for strip, c, lab in zip(paths, (OBSERVED, PREDICTED), ("observed", "predicted")):
        p = np.array(strip)
        if len(p):
            ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=np.array(c) / 255, lw=2, label=lab)
    for entity, c, lab, ls in (("/world/reference", REFERENCE, "training trajectory", "--"),
                               ("/world/future", FUTURE, "future (current C)", "-"),
                               ("/world/past", PAST, "past reconstruction", "-")):
        s = last(entity, "LineStrips3D:strips")
        if s:
            p = np.array(s[0])
            ax3.plot(p[:, 0], p[:, 1], p[:, 2], ls, color=np.array(c) / 255, lw=1.2, label=lab)
    d = last("/world/disturbed", "Points3D:positions")
    if d:
        d = np.array(d)
        ax3.scatter(d[:, 0], d[:, 1], d[:, 2], color=np.array(DISTURBED) / 255, s=14, label="disturbed")
    arm = last("/world/arm", "LineStrips3D:strips")
    if arm:
        a = np.array(arm[0])
        ax3.plot(a[:, 0], a[:, 1], a[:, 2], "-o", color="0.45", lw=4, ms=4, label="arm (FK of the joints)")
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title("arm and tip paths (3-D)")
    ax3.legend(loc="upper left", fontsize=7)
    ax3.set_box_aspect((1, 1, 1))
    try:
        ax3.set_aspect("equal")
    except Exception:
        pass
    sp, act = series("/perturb/active")

    def shade(ax):
        if len(sp):
            on = act[:, 0] > 0.5
            for s in sp[on]:
                ax.axvspan(s - 0.5, s + 0.5, color=np.array(DISTURBED) / 255, alpha=0.15, lw=0)

    for i, a in enumerate(AXES):
        ax = fig.add_subplot(gs[i, 1])
        s, v = series(f"/tip/{a}")
        if len(s):
            ax.plot(s, v[:, 0], color=np.array(OBSERVED) / 255, lw=1.2, label="observed")
            if v.shape[1] > 1:
                ax.plot(s, v[:, 1], color=np.array(PREDICTED) / 255, lw=1.2, label="predicted")
        shade(ax)
        ax.set_ylabel(f"{a} (m)")
        if i == 0:
            ax.legend(loc="upper right", fontsize=7, ncol=2)
            ax.set_title("tip position: observed vs predicted (step timeline)")
    ax = fig.add_subplot(gs[3, 1])
    s, e = series("/error/prediction")
    names = static.get(("/error/prediction", "SeriesLines:names")) or []
    if len(s):
        for k in range(e.shape[1]):
            ax.semilogy(s, np.abs(e[:, k]) + 1e-12, lw=1, label=names[k] if k < len(names) else f"series {k}")
        ax.legend(fontsize=6, ncol=2, loc="upper right")
    shade(ax)
    ax.set_xlabel("step")
    ax.set_title("prediction error per layer (disturbance shaded)", fontsize=9)
    axb = fig.add_subplot(gs[3, 0])
    bar = last("/class/vector", "BarChart:values")
    doc = static.get(("/class/names", "TextDocument:text"))
    classes = [ln.split(": ", 1)[1] for ln in doc[0].splitlines()] if doc else None
    if bar:
        b = np.asarray(bar[0]["buffer"] if isinstance(bar[0], dict) and "buffer" in bar[0] else bar, dtype=float).ravel()
        axb.bar(range(len(b)), b, color=np.array(PAST) / 255)
        if classes and len(classes) == len(b):
            axb.set_xticks(range(len(b)), classes, fontsize=7)
    axb.set_title("class vector C (last step)", fontsize=9)
    fig.suptitle(title or f"cernet live view: {Path(rrd).name}")
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return png
