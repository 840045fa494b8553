"""Live visualisation in Rerun: sinks, and what a saved recording holds when read back."""

import socket
import sys

import numpy as np
import pytest
import rerun as rr
import torch
from rerun.chunk import RrdReader

from cernet_cli import viz as V
from cernet_cli.viz import sinks as S
from cernet_cli.viz.logger import NULL, Frame, VizConfig, open_viz
from cernet_cli.viz.loop import LoopViz
from cernet_cli.viz.sinks import Sink, VizError, parse_sink


# --- reading a saved .rrd back --------------------------------------------------------------
class Rrd:
    """The temporal rows of every entity of a saved recording, in `step` order."""

    def __init__(self, path):
        self.chunks = RrdReader(path).stream().to_chunks()
        self.paths = {c.entity_path for c in self.chunks}

    def rows(self, entity, component):
        out = []
        for c in self.chunks:
            if c.entity_path != entity or c.is_static:
                continue
            rb = c.to_record_batch()
            if component not in rb.schema.names:
                continue
            steps = rb.column("step").to_pylist() if "step" in rb.schema.names else [None] * rb.num_rows
            out += [(s, v) for s, v in zip(steps, rb.column(component).to_pylist()) if v is not None]
        return sorted(out, key=lambda r: (r[0] is None, r[0] or 0))

    def values(self, entity, component):
        return [v for _, v in self.rows(entity, component)]

    def texts(self, entity):
        return [v[0] for v in self.values(entity, "TextLog:text")]

    def static(self, entity, component):
        for c in self.chunks:
            if c.entity_path == entity and c.is_static:
                rb = c.to_record_batch()
                if component in rb.schema.names:
                    return rb.column(component).to_pylist()[-1]
        return None


# --- what the 3-D view can place: rerun 0.41's transform frames, read back ---------------------
class Frames:
    """Rerun 0.41's transform rules, applied to a saved recording and its default blueprint.

    An entity is in the frame its ``CoordinateFrame`` names, else in its implicit frame
    ``tf#<path>``; an implicit frame hangs (identity) under its parent path's frame; a
    ``Transform3D`` with ``parent_frame``/``child_frame`` is an edge between named frames (without
    them: from ``tf#<entity>`` to its parent path's frame).  A 3-D view draws, in its target frame
    (``SpatialInformation.target_frame``, else its origin entity's frame), only what sits in the
    same tree; anything else gets the viewer's "No transform path from ... to the view's target
    frame" badge."""

    SPATIAL_3D = (
        "Points3D:",
        "LineStrips3D:",
        "Boxes3D:",
        "Mesh3D:",
        "Arrows3D:",
        "Ellipsoids3D:",
        "Capsules3D:",
        "Cylinders3D:",
        "Asset3D:",
        "TransformAxes3D:",
    )

    def __init__(self, path):
        reader = RrdReader(path)
        self.entity_frame = {}  # entity -> its CoordinateFrame
        self.edges = {}  # child frame -> [(step or None, parent, translation, quaternion)]
        self.spatial = set()  # entities with 3-D content
        self.named = set()  # every named (non-implicit) frame mentioned
        for c in reader.stream().to_chunks():
            rb = c.to_record_batch()
            names, e, n = rb.schema.names, c.entity_path, rb.num_rows

            def col(k, rb=rb, names=names, n=n):
                return rb.column(k).to_pylist() if k in names else [None] * n

            if any(k.startswith(self.SPATIAL_3D) for k in names):
                self.spatial.add(e)
            for v in col("CoordinateFrame:frame"):
                if v:
                    self.entity_frame[e] = v[0]
                    self.named.add(v[0])
            if not any(k.startswith("Transform3D:") for k in names):
                continue
            steps = [None] * n if c.is_static or "step" not in names else rb.column("step").to_pylist()
            for s, ch, pa, tr, q in zip(
                steps,
                col("Transform3D:child_frame"),
                col("Transform3D:parent_frame"),
                col("Transform3D:translation"),
                col("Transform3D:quaternion"),
            ):
                child = ch[0] if ch else f"tf#{e}"
                parent = pa[0] if pa else f"tf#{_parent(e)}"
                self.named.update(f for f in (child, parent) if not f.startswith("tf#"))
                self.edges.setdefault(child, []).append(
                    (s, parent, np.array(tr[0] if tr else [0, 0, 0], float), np.array(q[0] if q else [0, 0, 0, 1], float))
                )
        self.views = []  # the 3-D views of the default blueprint
        rows = {}
        for bp in reader.blueprints():
            for c in reader.stream(store=bp).to_chunks():
                rb = c.to_record_batch()
                for k in rb.schema.names:
                    if ":" in k:
                        v = rb.column(k).to_pylist()[-1]
                        rows.setdefault(c.entity_path, {})[k] = v[0] if isinstance(v, list) and len(v) == 1 else v
        for e, comp in rows.items():
            if comp.get("ViewBlueprint:class_identifier") == "3D":
                self.views.append(
                    dict(
                        name=comp.get("ViewBlueprint:display_name"),
                        origin=comp["ViewBlueprint:space_origin"],
                        target=rows.get(f"{e}/SpatialInformation", {}).get("SpatialInformation:target_frame"),
                    )
                )

    def frame_of(self, entity):
        return self.entity_frame.get(entity, f"tf#{entity}")

    def parent(self, frame, step=None):
        """(parent frame, translation, quaternion xyzw) at ``step`` (latest at; static rows always count)."""
        rows = [r for r in self.edges.get(frame, []) if r[0] is None or step is None or r[0] <= step]
        if rows:
            _, p, tr, q = max(rows, key=lambda r: -1 if r[0] is None else r[0])
            return p, tr, q
        if frame.startswith("tf#") and frame != "tf#/":
            return f"tf#{_parent(frame[3:])}", np.zeros(3), np.array([0, 0, 0, 1.0])
        return None

    def chain(self, frame, step=None):
        out = [frame]
        while (p := self.parent(out[-1], step)) is not None:
            assert p[0] not in out, f"a transform cycle through {p[0]}"
            out.append(p[0])
        return out

    def target(self, view):
        return view["target"] or self.frame_of("/" + view["origin"].strip("/"))

    def connected(self, frame, target, step=None):
        return self.chain(frame, step)[-1] == self.chain(target, step)[-1]

    def position(self, frame, target, step=None, point=(0, 0, 0)):
        """Where ``point`` of ``frame`` is in ``target`` (``target`` an ancestor of ``frame``)."""
        from scipy.spatial.transform import Rotation

        x = np.asarray(point, float)
        f = frame
        while f != target:
            p, tr, q = self.parent(f, step)
            x = Rotation.from_quat(q).apply(x) + tr
            f = p
        return x


def _parent(path):
    return "/" if path.count("/") <= 1 else path.rsplit("/", 1)[0]


def unresolved(path):
    """{3-D view: the entities and named frames of the recording its target frame cannot reach}."""
    fr = Frames(path)
    assert fr.views, "the recording has no 3-D view"
    out = {}
    for v in fr.views:
        target = fr.target(v)
        bad = [e for e in sorted(fr.spatial) if not fr.connected(fr.frame_of(e), target)]
        bad += [f for f in sorted(fr.named) if not fr.connected(f, target)]
        out[v["name"]] = bad
    return out


# --- sink specs -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "spec, kind, target",
    [
        (None, "off", None),
        ("off", "off", None),
        ("", "off", None),
        ("save:runs/a.rrd", "save", "runs/a.rrd"),
        ("spawn", "spawn", None),
        ("connect", "connect", V.DEFAULT_CONNECT_URL),
        ("connect:10.0.0.2:9877", "connect", "rerun+http://10.0.0.2:9877/proxy"),
        ("connect:rerun+http://h:1/proxy", "connect", "rerun+http://h:1/proxy"),
        ("serve", "serve", str(V.DEFAULT_SERVE_PORT)),
        ("serve:9999", "serve", "9999"),
        ("serve:0.0.0.0:9999", "serve", "0.0.0.0:9999"),
        ("serve:0.0.0.0:", "serve", f"0.0.0.0:{V.DEFAULT_SERVE_PORT}"),
    ],
)
def test_parse_sink(spec, kind, target):
    assert parse_sink(spec) == Sink(kind, target)


@pytest.mark.parametrize(
    "spec",
    ["save", "save:", "spawn:x", "serve:abc", "serve:70000", "grpc", "file:x.rrd", "serve:example.org:9876", "serve:0.0.0.0:x"],
)
def test_parse_sink_rejects(spec):
    with pytest.raises(VizError, match="--rerun"):
        parse_sink(spec)


def test_off_creates_no_stream(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("a recording stream was created for --rerun off")

    monkeypatch.setattr(rr, "RecordingStream", boom)
    v = open_viz("off", config=VizConfig(classes=list("ab")))
    assert v is NULL and not v.enabled
    v.begin("a")
    v.step(0, Frame(observed=[0, 0, 0], predicted=[1, 1, 1], class_vector=[1, 0], joints={"j": 0.0}))
    v.close()


def test_spawn_without_display_is_an_error(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    spawned = []
    monkeypatch.setattr(rr.RecordingStream, "spawn", lambda self, **k: spawned.append(k))
    with pytest.raises(VizError, match="needs a display"):
        open_viz("spawn")
    assert not spawned


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_with_no_viewer_is_an_error():
    port = _free_port()
    with pytest.raises(VizError, match="no Rerun viewer is listening"):
        open_viz(f"connect:127.0.0.1:{port}")


def test_serve_listens_with_a_memory_limit(monkeypatch):
    seen = {}
    real = rr.GrpcServerSink

    def spy(**k):
        seen.update(k)
        return real(**k)

    monkeypatch.setattr(rr, "GrpcServerSink", spy)
    port = _free_port()
    v = open_viz(f"serve:{port}", config=VizConfig(classes=list("ab")))
    try:
        assert seen["server_memory_limit"] == V.SERVE_MEMORY_LIMIT and seen["port"] == port
        assert seen["bind_ip"] == "127.0.0.1"  # this machine only (tests/faults/test_ports.py)
        assert S._listening(f"rerun+http://127.0.0.1:{port}/proxy")
        v.step(0, Frame(observed=[0.1, 0.2, 0.3]))
    finally:
        v.close()


# --- a known synthetic session, saved and read back ------------------------------------------
def test_saved_session_reads_back(tmp_path):
    from cernet_backends.reachy2021 import JOINTS, TIP_FRAME, URDF

    path = tmp_path / "s.rrd"
    classes = list("abc")
    rng = np.random.default_rng(0)
    obs, pred = rng.uniform(-0.5, 0.5, (12, 3)), rng.uniform(-0.5, 0.5, (12, 3))
    err = rng.uniform(0, 1, (12, 3))
    C = rng.normal(size=(12, 3))
    v = open_viz(f"save:{path}", config=VizConfig(classes=classes, arm_urdf=URDF, tip_frame=TIP_FRAME))
    v.begin("b", mode="infer", truth=obs)
    zero = dict.fromkeys(JOINTS, 0.0)
    for t in range(12):
        top = list(np.argsort(-C[t]))
        frame = Frame(
            observed=obs[t],
            predicted=pred[t],
            future=obs[t : t + 3],
            past=pred[: t + 1],
            layer_errors=err[t],
            class_vector=C[t],
            top=top,
            confidence=0.01 * t,
            disturbance=4 <= t <= 6,
            joints=zero if t < 11 else {**zero, "l_elbow_pitch": -np.pi / 2},
        )
        v.step(t, frame)
    v.close()

    r = Rrd(path)
    for p in [
        "/tip/x",
        "/tip/y",
        "/tip/z",
        "/world/paths",
        "/world/future",
        "/world/past",
        "/world/truth",
        "/world/arm",
        "/world/arm/l_forearm",
        "/world/table",
        "/world/disturbed",
        "/transforms",
        "/error/prediction",
        "/class/C",
        "/class/vector",
        "/class/confidence",
        "/class/top",
        "/class/names",
        "/perturb/active",
        "/log",
        "/reachy2021_left_arm",
    ]:
        assert p in r.paths, p
    # per-axis scalars: [observed, predicted] at steps 0..11
    for i, a in enumerate("xyz"):
        rows = r.rows(f"/tip/{a}", "Scalars:scalars")
        assert [s for s, _ in rows] == list(range(12))
        np.testing.assert_allclose(np.array([v for _, v in rows]), np.stack([obs[:, i], pred[:, i]], 1))
    assert r.static("/tip/x", "SeriesLines:names") == ["x observed", "x predicted"]
    e = np.array(r.values("/error/prediction", "Scalars:scalars"))
    np.testing.assert_allclose(e[:, 1:], err)
    np.testing.assert_allclose(e[:, 0], np.linalg.norm(pred - obs, axis=1))
    assert r.static("/error/prediction", "SeriesLines:names")[1:] == ["layer 0 |e| (bottom)", "layer 1 |e|", "layer 2 |e| (top)"]
    np.testing.assert_allclose(r.values("/class/C", "Scalars:scalars"), C)
    assert r.static("/class/C", "SeriesLines:names") == classes
    assert np.ravel(r.values("/perturb/active", "Scalars:scalars")).tolist() == [float(4 <= t <= 6) for t in range(12)]
    texts = r.texts("/class/top")
    assert len(texts) == 12
    assert texts[3].startswith(f"t=3  top-1 {classes[np.argmax(C[3])]}  top-2 {classes[np.argsort(-C[3])[1]]}")
    log = r.texts("/log")
    assert log[0] == "start b (infer)" and "disturbance on" in log and "disturbance off" in log
    # the 3-D path grows one point per step; the disturbed part is the observed tip at steps 4-6
    strips = r.values("/world/paths", "LineStrips3D:strips")
    assert [len(s[0]) for s in strips] == list(range(1, 13)) and [len(s[1]) for s in strips] == list(range(1, 13))
    np.testing.assert_allclose(strips[-1][0], obs)
    np.testing.assert_allclose(strips[-1][1], pred)
    np.testing.assert_allclose(r.values("/world/paths", "Points3D:positions")[5], [obs[5], pred[5]])
    np.testing.assert_allclose(r.values("/world/disturbed", "Points3D:positions")[-1], obs[4:7])
    # the arm is the URDF's frames under the world frame: where the viewer puts the tip frame is
    # the FK of backends/sim/reachy2021_left_arm.urdf (all joints 0, then elbow -90 deg); every link is drawn in its own frame
    fr = Frames(path)
    assert unresolved(path) == {"arm and tip paths (3-D)": []}
    assert fr.chain(TIP_FRAME, 0)[-3:] == ["torso", "tf#/world", "tf#/"]
    np.testing.assert_allclose(fr.position(TIP_FRAME, "tf#/world", 0), [0, 0.202, -0.6475], atol=1e-6)
    np.testing.assert_allclose(fr.position(TIP_FRAME, "tf#/world", 11), [0.3675, 0.202, -0.28], atol=1e-6)
    assert fr.frame_of("/world/arm/l_forearm") == "l_forearm" and "/world/arm/l_forearm" in fr.spatial
    # one joint transform per moving joint per step, with the URDF's frame names
    par = [v[0] for v in r.values("/transforms", "Transform3D:parent_frame")]
    ch = [v[0] for v in r.values("/transforms", "Transform3D:child_frame")]
    quat = np.array([v[0] for v in r.values("/transforms", "Transform3D:quaternion")])
    np.testing.assert_allclose(quat[: len(JOINTS)], [[0, 0, 0, 1]] * len(JOINTS), atol=1e-7)
    elbow = 11 * len(JOINTS) + JOINTS.index("l_elbow_pitch")
    np.testing.assert_allclose(quat[elbow], [0, -np.sqrt(0.5), 0, np.sqrt(0.5)], atol=1e-6)
    assert len(ch) == 12 * len(JOINTS) and ch[: len(JOINTS)] == [
        "l_shoulder",
        "l_shoulder_x",
        "l_upper_arm",
        "l_forearm",
        "l_wrist",
        "l_wrist2hand",
        "l_gripper_thumb",
    ]
    assert par[0] == "torso"
    bar = r.values("/class/vector", "BarChart:values")
    assert len(bar) == 12
    # the default blueprint travels in the file: one view per figure of the layout
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    origins = {}
    for c in reader.stream(store=bp).to_chunks():
        rb = c.to_record_batch()
        if "ViewBlueprint:space_origin" in rb.schema.names:
            origins[rb.column("ViewBlueprint:display_name").to_pylist()[-1][0]] = rb.column(
                "ViewBlueprint:space_origin"
            ).to_pylist()[-1][0]
    assert origins["arm and tip paths (3-D)"] == "world" and origins["tip y (m): observed vs predicted"] == "tip/y"
    assert fr.views[0]["target"] == "tf#/world"
    assert origins["class vector C (now)"] == "class/vector" and origins["prediction error per layer, disturbance"] == "error"
    assert len(origins) == 9


def test_a_given_class_vector_is_logged_every_step(tmp_path):
    """No ramps: the C plot holds each one-hot for its whole letter; the bar chart and the Top-1 log
    get one row per change, saying which class was given."""
    path = tmp_path / "g.rrd"
    v = open_viz(f"save:{path}", config=VizConfig(classes=list("ab")))
    v.begin("a")
    for t in range(5):
        v.step(t, Frame(observed=[0, 0, t], class_vector=[1.0, 0.0]))
    v.begin("b")
    for t in range(5):
        v.step(t, Frame(observed=[0, 0, t], class_vector=[0.0, 1.0], disturbance=t == 4))
    v.close()
    r = Rrd(path)
    rows = r.rows("/class/C", "Scalars:scalars")
    assert [s for s, _ in rows] == list(range(10))
    assert [np.argmax(c) for _, c in rows] == [0] * 5 + [1] * 5
    assert [s for s, _ in r.rows("/class/vector", "BarChart:values")] == [0, 5]
    assert r.texts("/class/top") == ["t=0  C given: top-1 a", "t=0  C given: top-1 b"]
    # each letter's start and last step in the session log (click "end" to see the whole letter)
    assert r.texts("/log") == ["start a", "end a (steps 0-4)", "start b", "disturbance on", "end b (steps 5-9)"]
    assert [s for s, _ in r.rows("/log", "TextLog:text")] == [0, 4, 5, 9, 9]
    # every line says its level: a row without one would show the last one logged (WARN)
    assert [v[0] for v in r.values("/log", "TextLog:level")] == ["INFO", "INFO", "INFO", "WARN", "INFO"]
    assert [len(s[0]) for s in r.values("/world/paths", "LineStrips3D:strips")] == [1, 2, 3, 4, 5] * 2  # restarts per letter
    assert [s for s, _ in r.rows("/tip/z", "Scalars:scalars")] == list(range(10))


def test_the_frame_check_catches_an_arm_outside_the_world_frame(tmp_path):
    """The recording the old logger wrote: the URDF's frames (root ``torso``) in a tree of their own,
    the paths under ``world/``, a 3-D view on ``/``.  The real viewer drew nothing there ("No
    transform path from tf#/world/... to the view's target frame"); the check must say so."""
    import rerun.blueprint as rrb

    from cernet_backends.reachy2021 import URDF

    path = tmp_path / "old.rrd"
    rec = rr.RecordingStream("cernet", make_default=False, make_thread_default=False)
    rec.save(path, default_blueprint=rrb.Blueprint(rrb.Spatial3DView(origin="/", contents="/**", name="3-D")))
    rec.log_file_from_path(URDF, static=True)
    rec.set_time("step", sequence=0)
    rec.log("world/paths", rr.LineStrips3D([[[0.3, 0.1, -0.4], [0.3, 0.2, -0.4]]]))
    rec.log("transforms", rr.Transform3D(translation=[0, 0.19, 0], parent_frame="torso", child_frame="l_shoulder"))
    rec.flush()
    rec.disconnect()
    bad = unresolved(path)["3-D"]
    assert "torso" in bad and "l_shoulder" in bad and "left_tip" in bad


def _blueprint_rows(path):
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    rows = {}
    for c in reader.stream(store=bp).to_chunks():
        rb = c.to_record_batch()
        for k in rb.schema.names:
            if ":" in k:
                rows[(c.entity_path, k)] = rb.column(k).to_pylist()[-1]
    return rows


@pytest.mark.parametrize("simulated, timeline", [(True, "step"), (False, "time")])
def test_the_clock_and_the_plots_window_follow_the_backend(tmp_path, simulated, timeline):
    """A simulator's steps are its time (the viewer opens on `step`); a robot runs on the wall clock
    (it opens on `time`).  The plots show one letter: a window as long as the reference, ending at
    the time cursor."""
    from types import SimpleNamespace

    from cernet_cli.experiments.generate import GenStep

    path = tmp_path / "c.rrd"
    backend = SimpleNamespace(
        features=SimpleNamespace(control_period=0.04, simulated=simulated),
        joint_positions=lambda: None,
        arm_description=lambda: None,
    )
    v = open_viz(f"save:{path}", config=VizConfig(classes=list("ab")))
    hook = LoopViz(v, backend, truth=SimpleNamespace(classes=["a"], trajectories=[np.zeros((37, 3))]))
    for t in range(3):
        z = np.zeros(3)
        hook.on_step("a", t, GenStep("a", t, np.ones(3), z, z, z, z, np.zeros(2), np.array([1.0, 0.0])))
    v.close()
    rows = _blueprint_rows(path)
    assert rows[("/time_panel", "TimePanelBlueprint:timeline")] == [timeline]
    ranges = [v[0] for k, v in rows.items() if k[1] == "VisibleTimeRanges:ranges"]
    assert len(ranges) == 5 and all(r["timeline"] == timeline for r in ranges)  # tip x/y/z, errors, C
    span = ranges[0]["range"]
    assert span["end"] == 0 and span["start"] == (-36 if simulated else -round(37 * 0.04 * 1e9))
    tl = [c.to_record_batch() for c in Rrd(path).chunks if c.entity_path == "/tip/x" and not c.is_static]
    secs = np.concatenate([b.column("time").cast("int64").to_numpy() for b in tl]) / 1e9
    if simulated:
        np.testing.assert_allclose(secs, [0.0, 0.04, 0.08], atol=1e-9)
    else:
        assert np.all(np.diff(secs) >= 0) and secs[-1] < 5


def test_takes_draw_each_run_against_its_own_take():
    """``cernet generate --takes``: every run begins with the take it reproduces as its reference
    (in run order), noted by its number among its letter's takes; without takes, the class's take."""
    from types import SimpleNamespace

    from cernet_cli.experiments.generate import GenStep

    begun = []
    v = SimpleNamespace(
        has_arm=True,
        set_clock=lambda *a, **k: None,
        begin=lambda label, mode="", truth=None, note="": begun.append((label, truth, note)),
        step=lambda *a, **k: None,
    )
    takes = np.arange(4 * 5 * 3, dtype=float).reshape(4, 5, 3)
    hook = LoopViz(v, truth=SimpleNamespace(classes=["a", "b"], trajectories=takes[:2]), takes=takes)
    z = np.zeros(3)
    for label in "aaba":
        for t in range(2):
            hook.on_step(label, t, GenStep(label, t, z, z, z, z, z, np.zeros(2), np.zeros(2)))
    assert [(l, n) for l, _, n in begun] == [("a", "take #1"), ("a", "take #2"), ("b", "take #1"), ("a", "take #3")]
    for (_, ref, _), own in zip(begun, takes):
        np.testing.assert_array_equal(ref, own)
    begun.clear()
    plain = LoopViz(v, truth=SimpleNamespace(classes=["a", "b"], trajectories=takes[:2]))
    for label in "ab":
        plain.on_step(label, 0, GenStep(label, 0, z, z, z, z, z, np.zeros(2), np.zeros(2)))
    assert [n for *_, n in begun] == ["", ""] and np.array_equal(begun[1][1], takes[1])


# --- a real run: a tiny trained model generating on the simulator ----------------------------
@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.model.memory import load_model
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    torch.manual_seed(0)
    ds = load_dataset("builtin").select(list("ab"))
    out = tmp_path_factory.mktemp("tiny") / "run"
    train(TrainConfig(preset="D", seeds=1, epochs=15, rule=BPTTConfig(lr=3e-3)), ds, out=out)
    return out, load_model(out), ds


def test_generation_in_the_simulator_reads_back(tmp_path, tiny_model):
    from cernet_backends.sim import SimBackend
    from cernet_cli.experiments.generate import LiveOptions, generate
    from cernet_cli.metrics.recovery import Perturbation
    from cernet_cli.robot.loop import session

    _, mem, ds = tiny_model
    path = tmp_path / "gen.rrd"
    T = 30
    p = Perturbation("offset", 0.03, "x", start=10, end=12)
    v = open_viz(f"save:{path}", config=VizConfig(classes=mem.classes))
    hook = LoopViz(v, truth=ds, perturbation=p, horizon=8, future_every=5)
    with session(SimBackend()) as be:
        hook.backend = be
        hook.on_run("model", True)
        g = generate(mem, be, ["a", "b"], steps=T, perturbation=p, options=LiveOptions(on_step=hook.on_step, **hook.future))
    v.close()
    r = Rrd(path)
    n = 2 * T
    for a, i in zip("xyz", range(3)):
        rows = r.rows(f"/tip/{a}", "Scalars:scalars")
        assert [s for s, _ in rows] == list(range(n))
        vals = np.array([v for _, v in rows])
        np.testing.assert_allclose(vals[:, 0], g.observed[:, :, i].ravel())
        np.testing.assert_allclose(vals[:, 1], g.predictions[:, :, i].ravel())
    e = np.array(r.values("/error/prediction", "Scalars:scalars"))
    assert e.shape == (n, 4)  # output + preset D's 3 layers
    np.testing.assert_allclose(e[:, 1:], g.layer_error.reshape(n, -1), rtol=1e-6)
    np.testing.assert_allclose(e[:, 0], np.linalg.norm(g.predictions - g.observed, axis=-1).ravel())
    # the class vector is the letter's one-hot, logged every step
    assert [np.argmax(c) for c in r.values("/class/C", "Scalars:scalars")] == [0] * T + [1] * T
    act = np.ravel(r.values("/perturb/active", "Scalars:scalars")).reshape(2, T)
    assert act[0].nonzero()[0].tolist() == [10, 11, 12] and act[1].nonzero()[0].tolist() == [10, 11, 12]
    # future prediction every 5th step, 8 steps long, open loop from the state
    fut = r.rows("/world/future", "LineStrips3D:strips")
    assert [s for s, _ in fut] == [s for s in range(n) if s % T % 5 == 0] and all(len(f[0]) == 8 for _, f in fut)
    # the arm in 3-D: the viewer puts the URDF's tip frame on the measured tip (noise-free
    # simulator), in the frame of the paths
    fr = Frames(path)
    assert unresolved(path) == {"arm and tip paths (3-D)": []}
    tips = np.array([fr.position("left_tip", "tf#/world", s) for s in range(n)])
    np.testing.assert_allclose(tips, g.observed.reshape(n, 3), atol=1e-6)
    assert "/reachy2021_left_arm" in r.paths
    # the simulator's clock: `time` is step x control period
    tl = [c.to_record_batch() for c in r.chunks if c.entity_path == "/tip/x" and not c.is_static]
    steps = np.concatenate([b.column("step").to_numpy() for b in tl])
    secs = np.concatenate([b.column("time").cast("int64").to_numpy() for b in tl]) / 1e9
    np.testing.assert_allclose(secs, steps * be.features.control_period, atol=1e-6)
    log = r.texts("/log")
    assert log[0] == "start a (model, perturbed)" and "start b (model, perturbed)" in log
    assert log[-1] == f"end b (steps {T}-{2 * T - 1})"
    np.testing.assert_allclose(r.values("/world/truth", "LineStrips3D:strips")[0][0], ds.trajectories[0], rtol=1e-6)


def test_recognition_steps_and_replayed_trials(tmp_path):
    from types import SimpleNamespace

    path = tmp_path / "inf.rrd"
    classes = list("abcd")
    rng = np.random.default_rng(1)
    v = open_viz(f"save:{path}", config=VizConfig(classes=classes))
    hook = LoopViz(v, mode="infer")
    hook.on_letter("c")
    Cs = rng.normal(size=(6, 4))
    for t in range(6):  # what recognise_live passes: (t, StepResult)
        r = SimpleNamespace(
            C=Cs[t],
            top=list(np.argsort(-Cs[t])),
            mse=0.1 / (t + 1),
            future=rng.normal(size=(5, 3)),
            observed=rng.normal(size=3),
            past=rng.normal(size=(t + 1, 3)),
        )
        hook.on_infer_step(t, r)
    # a batch of finished trials, replayed as columns after the live part
    obs, C, mse = rng.normal(size=(2, 10, 3)), rng.normal(size=(2, 10, 4)), rng.uniform(size=(2, 10))
    for b, label in enumerate("ab"):
        v.replay(label, obs[b], C[b], mse[b], mode=f"trial {b + 1}")
    v.close()
    r = Rrd(path)
    rows = r.rows("/class/C", "Scalars:scalars")
    assert [s for s, _ in rows] == list(range(26))
    np.testing.assert_allclose([v for _, v in rows], np.concatenate([Cs, C[0], C[1]]))
    np.testing.assert_allclose(
        np.ravel(r.values("/class/confidence", "Scalars:scalars")), np.concatenate([0.1 / np.arange(1, 7), mse[0], mse[1]])
    )
    np.testing.assert_allclose(np.array(r.values("/tip/y", "Scalars:scalars"))[6:, 0], obs[:, :, 1].ravel())
    top = r.texts("/class/top")
    assert len(top) == 26 and top[0].startswith(f"t=0  top-1 {classes[np.argmax(Cs[0])]}")
    assert top[6 + 3].startswith(f"t=3  top-1 {classes[np.argmax(C[0, 3])]}  top-2 {classes[np.argsort(-C[0, 3])[1]]}")
    assert [s for s, _ in r.rows("/class/vector", "BarChart:values")] == [0, 1, 2, 3, 4, 5, 15, 25]
    assert r.texts("/log") == [
        "start c (infer)",
        "end c (steps 0-5)",
        "start a (trial 1)",
        "end a (steps 6-15)",
        "start b (trial 2)",
        "end b (steps 16-25)",
    ]
    assert len(r.values("/world/past", "LineStrips3D:strips")) == 6


def test_preview_draws_a_saved_recording(tmp_path):
    import matplotlib.image as mpimg

    path = tmp_path / "p.rrd"
    v = open_viz(f"save:{path}", config=VizConfig(classes=list("ab")))
    v.begin("a", truth=np.zeros((5, 3)))
    for t in range(5):
        frame = Frame(
            observed=[0.3, 0.2, -0.4 + 0.01 * t],
            predicted=[0.3, 0.2, -0.4],
            layer_errors=[0.1, 0.01],
            class_vector=[1.0, 0.0],
            disturbance=t == 2,
        )
        v.step(t, frame)
    v.close()
    png = V.preview(path, tmp_path / "p.png")
    img = mpimg.imread(png)
    assert img.shape[0] > 400 and img.shape[1] > 800 and img.std() > 0.05  # a drawn figure, not a blank page


# --- the commands ---------------------------------------------------------------------------
def test_live_commands_take_rerun(tmp_path, tiny_model, monkeypatch):
    from typer.testing import CliRunner

    from cernet_cli.cli import app

    run, mem, _ = tiny_model
    cli = CliRunner()
    res = cli.invoke(
        app,
        [
            "generate",
            "--model",
            str(run),
            "--letters",
            "b",
            "--steps",
            "15",
            "--out",
            str(tmp_path / "g"),
            "--rerun",
            f"save:{tmp_path / 'g.rrd'}",
        ],
    )
    assert res.exit_code == 0, res.output
    r = Rrd(tmp_path / "g.rrd")
    assert len(r.rows("/tip/x", "Scalars:scalars")) == 15
    assert r.texts("/log") == [f"cernet generate --model {run}", "start b (closed loop)", "end b (steps 0-14)"]
    assert unresolved(tmp_path / "g.rrd") == {"arm and tip paths (3-D)": []}
    res = cli.invoke(
        app,
        ["record", "--letters", "a", "--steps", "12", "--out", str(tmp_path / "rec"), "--rerun", f"save:{tmp_path / 'r.rrd'}"],
    )
    assert res.exit_code == 0, res.output
    r = Rrd(tmp_path / "r.rrd")
    assert len(r.rows("/tip/z", "Scalars:scalars")) == 12 and {
        s for s, _ in r.rows("/transforms", "Transform3D:quaternion")
    } == set(range(12))
    assert unresolved(tmp_path / "r.rrd") == {"arm and tip paths (3-D)": []}
    res = cli.invoke(
        app,
        [
            "perturb",
            "--model",
            str(run),
            "--letters",
            "a",
            "--kind",
            "offset",
            "--no-open-loop",
            "--rerun",
            f"save:{tmp_path / 'p.rrd'}",
        ],
    )
    assert res.exit_code == 0, res.output
    r = Rrd(tmp_path / "p.rrd")
    assert [l for l in r.texts("/log") if l.startswith("start")] == [
        "start a (offset, model, unperturbed)",
        "start a (offset, model, perturbed)",
    ]
    assert np.ravel(r.values("/perturb/active", "Scalars:scalars")).sum() == 6  # steps 40-45 of the perturbed run
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    for cmd in (["generate", "--model", str(run)], ["record"], ["perturb", "--model", str(run)]):
        res = cli.invoke(app, cmd + ["--rerun", "spawn"])
        assert res.exit_code == 2 and "needs a display" in res.output, res.output


def test_infer_takes_rerun(tmp_path, tiny_model):
    from typer.testing import CliRunner

    from cernet_cli.cli import app

    run, mem, _ = tiny_model
    cli = CliRunner()
    res = cli.invoke(
        app,
        [
            "infer",
            "--model",
            str(run),
            "--live",
            "--letters",
            "b",
            "--iters",
            "1",
            "--window",
            "10",
            "--rerun",
            f"save:{tmp_path / 'live.rrd'}",
        ],
    )
    assert res.exit_code == 0, res.output
    r = Rrd(tmp_path / "live.rrd")
    T = mem.steps
    assert len(r.rows("/tip/x", "Scalars:scalars")) == T and len(r.rows("/class/C", "Scalars:scalars")) == T
    past = r.values("/world/past", "LineStrips3D:strips")
    assert len(past) == T and len(past[-1][0]) == 11  # the window [t-W, t] of the last step
    assert len(r.texts("/class/top")) == T and {s for s, _ in r.rows("/transforms", "Transform3D:quaternion")} == set(range(T))
    assert unresolved(tmp_path / "live.rrd") == {"arm and tip paths (3-D)": []}
    res = cli.invoke(
        app,
        [
            "infer",
            "--model",
            str(run),
            "--letters",
            "ab",
            "--letter-trials",
            "1",
            "--iters",
            "1",
            "--no-dtw",
            "--rerun",
            f"save:{tmp_path / 'batch.rrd'}",
        ],
    )
    assert res.exit_code == 0, res.output
    r = Rrd(tmp_path / "batch.rrd")
    assert [s for s, _ in r.rows("/class/C", "Scalars:scalars")] == list(range(2 * T))
    assert [l for l in r.texts("/log") if l.startswith("start")] == ["start a (trial 1)", "start b (trial 2)"]


def test_viz_settings_and_steps_go_in_one_way(tmp_path):
    """open_viz, RerunViz and Viz.step take a VizConfig / a Frame, never their fields as keywords
    (a TypeError, by the no-op logger too), nor a dict of them."""
    from cernet_cli.viz.logger import RerunViz

    with pytest.raises(TypeError, match="classes"):
        open_viz("off", classes=list("ab"))
    with pytest.raises(TypeError, match="title"):
        RerunViz(parse_sink(f"save:{tmp_path / 'r.rrd'}"), title="t")
    with pytest.raises(TypeError, match="VizConfig"):
        open_viz("off", config={"classes": list("ab")})
    with pytest.raises(TypeError, match="observed"):
        NULL.step(0, observed=[0, 0, 0])
    with pytest.raises(TypeError, match="Frame"):
        NULL.step(0, {"observed": [0, 0, 0]})
    v = open_viz(f"save:{tmp_path / 's.rrd'}", config=VizConfig(classes=list("ab")))
    with v, pytest.raises(TypeError, match="observed"):
        v.step(0, observed=[0, 0, 0])


@pytest.mark.parametrize(
    "settings, field",
    [
        ({"classes": "ab"}, "classes"),
        ({"arm_urdf": 3}, "arm_urdf"),
        ({"tip_frame": 1}, "tip_frame"),
        ({"dt": 0}, "dt"),
        ({"dt": "fast"}, "dt"),
        ({"title": ["t"]}, "title"),
        ({"blueprint": "yes"}, "blueprint"),
        ({"console": object()}, "console"),
    ],
)
def test_a_viz_config_is_checked_once_when_built(settings, field):
    with pytest.raises(VizError, match=f"^VizConfig: {field} must be") as e:
        VizConfig(**settings)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    "values, field",
    [
        ({"observed": [0, 0]}, "observed"),
        ({"predicted": [[0, 0, 0], [1, 1, 1]]}, "predicted"),
        ({"future": np.zeros((4, 2))}, "future"),
        ({"past": np.zeros(3)}, "past"),
        ({"layer_errors": np.zeros((2, 2))}, "layer_errors"),
        ({"class_vector": ["a", "b"]}, "class_vector"),
        ({"top": [0.5]}, "top"),
        ({"confidence": "low"}, "confidence"),
        ({"disturbance": "on"}, "disturbance"),
        ({"joints": [0.1, 0.2]}, "joints"),
        ({"forces": [(np.zeros(3), np.zeros(2))]}, "forces"),
        ({"forces": [np.zeros(3)]}, "forces"),
    ],
)
def test_a_frame_is_checked_once_when_built(values, field):
    with pytest.raises(VizError, match=f"^Frame: {field} must be") as e:
        Frame(**values)
    assert "\n" not in str(e.value)


def test_a_frame_holds_typed_values():
    """Array-likes become float64 arrays of the documented shapes, once, in the Frame itself."""
    f = Frame(
        observed=[0, 0, 1],
        predicted=np.ones((1, 3), dtype=np.float32),
        future=[],
        past=[[0, 0, 0], [1, 1, 1]],
        layer_errors=0.5,
        class_vector=[1, 0],
        top=(np.int64(1), 0),
        confidence=np.float32(0.25),
        disturbance=np.bool_(True),
        forces=[([0, 0, 0], [1, 0, 0])],
    )
    assert f.observed.dtype == np.float64 and f.observed.shape == (3,) and f.predicted.shape == (3,)
    assert f.future.shape == (0, 3) and f.past.shape == (2, 3)
    assert f.layer_errors.shape == (1,) and f.class_vector.shape == (2,)
    assert f.top == [1, 0] and f.confidence == 0.25 and type(f.confidence) is float
    assert f.disturbance is True
    assert f.forces[0][1].tolist() == [1.0, 0.0, 0.0]
    assert VizConfig(classes=("a", "b"), dt=1).classes == ["a", "b"] and VizConfig(dt=1).dt == 1.0
