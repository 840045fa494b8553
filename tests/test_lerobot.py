"""Recordings that travel: joints and timestamps in the .npz, LeRobotDataset v3.0 export and import,
checked against the layout as LeRobot documents it, a dataset written by an independent script,
hostile folders, and Rerun's own LeRobot loader."""

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cernet_backends.reachy2021 import JOINTS, TIP_FRAME, URDF
from cernet_backends.sim import SimBackend
from cernet_cli.cli import app
from cernet_cli.data.dataset import Dataset, DatasetError, import_raw_npy, load_dataset, save_dataset
from cernet_cli.data.lerobot import LeRobotError, export_lerobot, import_lerobot
from cernet_cli.experiments.record import RecordOptions, record
from cernet_cli.robot.loop import session


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


# --- the layout as the LeRobot project documents it ------------------------------------------
# Written from the LeRobot docs ("LeRobotDataset v3.0": meta/info.json, meta/stats.json,
# meta/tasks.parquet, meta/episodes/chunk-*/file-*.parquet, data/chunk-*/file-*.parquet) and from
# lerobot/datasets/utils.py (DEFAULT_FEATURES, DEFAULT_DATA_PATH, create_empty_dataset_info,
# write_tasks via pandas, the episode columns), not from our writer.
DOC_INFO_KEYS = {
    "codebase_version",
    "robot_type",
    "total_episodes",
    "total_frames",
    "total_tasks",
    "chunks_size",
    "data_files_size_in_mb",
    "video_files_size_in_mb",
    "fps",
    "splits",
    "data_path",
    "video_path",
    "features",
}
DOC_DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
DOC_DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
DOC_EPISODE_COLUMNS = {
    "episode_index": pa.int64(),
    "tasks": pa.list_(pa.string()),
    "length": pa.int64(),
    "data/chunk_index": pa.int64(),
    "data/file_index": pa.int64(),
    "dataset_from_index": pa.int64(),
    "dataset_to_index": pa.int64(),
    "meta/episodes/chunk_index": pa.int64(),
    "meta/episodes/file_index": pa.int64(),
}
DOC_STATS = {"min", "max", "mean", "std", "count"}


def doc_arrow_type(feature):
    """How datasets/LeRobot store a feature: shape [1] a plain value, shape [n] Sequence(length=n)."""
    value = getattr(pa, feature["dtype"])()
    return value if feature["shape"] == [1] else pa.list_(value, feature["shape"][0])


def _ref(K=3, T=40):
    t = np.linspace(0, 1, T)[:, None]
    base = np.array([0.3, 0.2, -0.4])
    return Dataset(
        np.stack([base + np.hstack([0.08 * t, 0.03 * np.sin(6 * t * (k + 1)), 0 * t]) for k in range(K)]), list("abcd"[:K])
    )


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A `cernet record --backend sim` run: tip positions, joints, timestamps."""
    d = tmp_path_factory.mktemp("rec")
    save_dataset(_ref(), d / "ref.npz")
    r = cli(
        "record",
        "--backend",
        "sim",
        "--letters",
        "abc",
        "--steps",
        40,
        "--countdown",
        0,
        "--person-draws",
        d / "ref.npz",
        "--out",
        d / "rec",
    )
    assert r.exit_code == 0, r.output
    return d / "rec" / "demonstrations.npz"


# --- the .npz's optional fields --------------------------------------------------------------
def test_record_stores_joints_and_timestamps(recording):
    ds = load_dataset(recording)
    assert ds.joint_names == list(JOINTS) and ds.joints.shape == (3, 40, len(JOINTS))
    assert ds.timestamps.shape == (3, 40) and np.allclose(ds.timestamps, np.arange(40) * 0.05)
    assert ds.commands is None  # a compliant arm gets no commands
    # the joints are the ones that put the tip where it was measured (the sim has no sensor noise)
    with session(SimBackend()) as b:
        kin = b.arm.kin
        assert np.abs(kin.fk(ds.joints[1, 17]) - ds.trajectories[1, 17]).max() < 1e-5


def test_record_resume_keeps_the_extras(tmp_path):
    with session(SimBackend(variation="none")) as b:
        record(b, "a", steps=30, out=tmp_path, person_draws=_ref())
    with session(SimBackend(variation="none")) as b:
        record(b, "ab", steps=30, out=tmp_path, person_draws=_ref())
    ds = load_dataset(tmp_path / "demonstrations.npz")
    assert ds.labels == ["a", "b"] and ds.joints.shape == (2, 30, 7) and ds.timestamps.shape == (2, 30)
    # resuming a file recorded without joints: the new letters cannot complete the field, so none
    old = tmp_path / "old"
    save_dataset(Dataset(_ref(1, 30).trajectories, ["a"]), old / "demonstrations.npz")
    with session(SimBackend(variation="none")) as b:
        res = record(b, "ab", steps=30, out=old, person_draws=_ref())
    assert res.dataset.joints is None and len(res.dataset) == 2


def test_record_on_a_robot_without_joints_uses_the_wall_clock():
    from cernet_cli.robot.backend import Backend, Features

    class Plain(Backend):  # a real-time robot that reports no joints
        name = "plain"
        features = Features(control_period=0.01, simulated=False)

        def connect(self): ...
        def observe(self):
            return np.array([0.3, 0.2, -0.4])

        def command(self, t): ...
        def set_compliant(self, on): ...
        def close(self): ...

    ds = record(Plain(), "a", steps=6, options=RecordOptions(min_extent=0)).dataset  # a robot nobody moves: no extent floor here
    assert ds.joints is None and ds.joint_names is None
    d = np.diff(ds.timestamps[0])
    assert ds.timestamps[0, 0] < 0.005 and np.all(d > 0.005)  # paced at 10 ms by the wall clock


def test_extras_round_trip_select_and_old_files(tmp_path):
    ds = _ref()
    K, T = ds.trajectories.shape[:2]
    rich = Dataset(
        ds.trajectories,
        ds.labels,
        joints=np.ones((K, T, 2)),
        joint_names=["j1", "j2"],
        commands=ds.trajectories + 0.01,
        timestamps=np.tile(np.arange(T) * 0.05, (K, 1)),
    )
    back = load_dataset(save_dataset(rich, tmp_path / "rich.npz"))
    assert back.joint_names == ["j1", "j2"] and np.array_equal(back.joints, rich.joints)
    assert np.array_equal(back.commands, rich.commands) and np.array_equal(back.timestamps, rich.timestamps)
    part = back.select(["b"])
    assert part.joints.shape == (1, T, 2) and np.array_equal(part.commands[0], rich.commands[1])
    assert back.first_per_class().timestamps.shape == (3, T)
    # a file written before these fields existed
    np.savez(tmp_path / "old.npz", trajectories=ds.trajectories, labels=np.array(ds.labels))
    old = load_dataset(tmp_path / "old.npz")
    assert old.joints is None and old.joint_names is None and old.commands is None and old.timestamps is None


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"joints": np.ones((3, 40, 2)), "joint_names": ["a"]}, "2 joints but 1 joint_names"),
        ({"joints": np.ones((3, 40, 2)), "joint_names": ["a", "a"]}, "unique"),
        ({"joints": np.ones((3, 39, 2)), "joint_names": ["a", "b"]}, "shape"),
        ({"joints": np.full((3, 40, 1), np.nan), "joint_names": ["a"]}, "NaN"),
        ({"joint_names": ["a"]}, "without joints"),
        ({"commands": np.ones((3, 40, 2))}, r"shape \(3, 40, 3\)"),
        ({"timestamps": -np.tile(np.arange(40.0), (3, 1))}, "backwards"),
        ({"timestamps": np.array([["x"] * 40] * 3)}, "numbers"),
    ],
)
def test_extras_are_validated(kw, match):
    with pytest.raises(DatasetError, match=match):
        Dataset(_ref().trajectories, list("abc"), **kw)


# --- export -> import --------------------------------------------------------------------------
def test_round_trip_paper_data(shared, tmp_path):
    ds = import_raw_npy(shared / "data" / "reachy_alphabet_26x100x3.npy")
    out = export_lerobot(ds, tmp_path / "lr")
    back = import_lerobot(out)
    assert back.labels == ds.labels and back.dt == ds.dt
    np.testing.assert_array_equal(back.trajectories, ds.trajectories.astype(np.float32))
    assert back.joints is None and back.commands is None
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 26 and info["total_frames"] == 2600 and info["total_tasks"] == 26


def test_round_trip_recording_and_forward_kinematics(recording, tmp_path):
    ds = load_dataset(recording)
    r = cli("data", "export", recording, "--format", "lerobot", "--out", tmp_path / "lr")
    assert r.exit_code == 0, r.output
    r = cli("data", "import", tmp_path / "lr", "--out", tmp_path / "back.npz")
    assert r.exit_code == 0, r.output
    back = load_dataset(tmp_path / "back.npz")
    assert back.labels == ds.labels and back.joint_names == ds.joint_names
    np.testing.assert_array_equal(back.trajectories, ds.trajectories)
    np.testing.assert_array_equal(back.joints, ds.joints)
    np.testing.assert_allclose(back.timestamps, ds.timestamps, rtol=1e-6, atol=1e-7)  # float32 in parquet
    # the tip again, from the joint states through the arm's URDF
    r = cli("data", "import", tmp_path / "lr", "--urdf", URDF, "--tip-frame", TIP_FRAME, "--out", tmp_path / "fk.npz")
    assert r.exit_code == 0, r.output
    fk = load_dataset(tmp_path / "fk.npz")
    assert np.abs(fk.trajectories - ds.trajectories).max() < 1e-5
    assert fk.metadata["lerobot"]["ee"].startswith("fk:")


def test_several_data_files_and_resampling(recording, tmp_path):
    ds = load_dataset(recording)
    out = export_lerobot(ds, tmp_path / "lr", file_mb=1e-3)  # tiny files: one episode each
    assert len(list((out / "data").glob("chunk-000/file-*.parquet"))) == 3
    back = import_lerobot(out, steps=60)
    assert back.trajectories.shape == (3, 60, 3) and back.joints.shape == (3, 60, 7)
    np.testing.assert_allclose(back.trajectories[:, [0, -1]], ds.trajectories[:, [0, -1]], atol=1e-7)
    assert back.dt == pytest.approx(39 * 0.05 / 59)
    with pytest.raises(LeRobotError, match="not an empty folder"):
        export_lerobot(ds, out)


def test_generation_steps_export_with_actions(recording, tmp_path):
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    train(TrainConfig(preset="A", epochs=3, threads=1), load_dataset(recording), out=tmp_path / "model")
    r = cli("generate", "--model", tmp_path / "model", "--letters", "ab", "--out", tmp_path / "gen")
    assert r.exit_code == 0, r.output
    steps = np.load(tmp_path / "gen" / "steps.npz")
    assert steps["joints"].shape == (2, 40, 7) and list(steps["joint_names"]) == list(JOINTS)
    assert np.allclose(steps["timestamps"], np.arange(40) * 0.05)
    r = cli("data", "export", tmp_path / "gen" / "steps.npz", "--out", tmp_path / "lr")
    assert r.exit_code == 0, r.output
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert info["features"]["action"] == {"dtype": "float32", "shape": [3], "names": ["x", "y", "z"]}
    back = import_lerobot(tmp_path / "lr")
    np.testing.assert_array_equal(back.commands, steps["commands"].astype(np.float32))
    np.testing.assert_array_equal(back.trajectories, steps["observed"].astype(np.float32))


def test_schema_matches_the_documented_layout(recording, tmp_path):
    ds = load_dataset(recording)
    out = export_lerobot(ds, tmp_path / "lr")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert DOC_INFO_KEYS <= set(info) and info["codebase_version"] == "v3.0"
    assert info["data_path"] == DOC_DATA_PATH and info["fps"] == 20 and isinstance(info["fps"], int)
    assert info["splits"] == {"train": "0:3"} and info["chunks_size"] == 1000
    feats = info["features"]
    for key, f in DOC_DEFAULT_FEATURES.items():
        assert feats[key] == f, key
    assert feats["observation.state"] == {"dtype": "float32", "shape": [7], "names": list(JOINTS)}
    assert feats["observation.ee_pos"] == {"dtype": "float32", "shape": [3], "names": ["x", "y", "z"]}
    assert "action" not in feats  # a recording has no commands
    data = pq.read_table(out / DOC_DATA_PATH.format(chunk_index=0, file_index=0))
    assert set(data.column_names) == set(feats)
    for key, f in feats.items():
        assert data.schema.field(key).type == doc_arrow_type(f), key
    assert data["index"].to_pylist() == list(range(120))
    assert data["episode_index"].to_pylist() == sorted(list(range(3)) * 40)
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet")
    for col, typ in DOC_EPISODE_COLUMNS.items():
        assert episodes.schema.field(col).type == typ, col
    assert episodes["dataset_from_index"].to_pylist() == [0, 40, 80] and episodes["tasks"].to_pylist() == [["a"], ["b"], ["c"]]
    assert {c.split("/")[-1] for c in episodes.column_names if c.startswith("stats/observation.ee_pos/")} >= DOC_STATS
    # tasks: read the way LeRobot's load_tasks (pandas) sees it: the task string is the index
    tasks = pq.read_table(out / "meta/tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    assert tasks["task"].to_pylist() == ["a", "b", "c"] and tasks["task_index"].to_pylist() == [0, 1, 2]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert set(stats) == set(feats) and all(DOC_STATS <= set(s) for s in stats.values())
    assert len(stats["observation.state"]["mean"]) == 7 and stats["index"]["count"] == [120]
    assert stats["observation.ee_pos"]["min"] == pytest.approx(ds.trajectories.reshape(-1, 3).min(0).tolist())


# --- a LeRobot dataset not written by us --------------------------------------------------------
def _third_party(root, version="v3.0", ee=False, fps=20, lengths=(80, 95, 110, 100, 90, 120)):
    """A small script following the published v3.0 (or v2.1) layout: a 7-joint arm, joint states
    in observation.state, 7-D joint targets in action, tasks as sentences, episodes of different
    lengths, variable-size list columns, two data files."""
    rng = np.random.default_rng(0)
    names = list(JOINTS)
    tasks = ["draw the letter a", "draw the letter b"]
    home = np.array([0.0, 0.3, 0.0, -1.3, 0.0, 0.2, 0.0])
    eps = []
    for e, n in enumerate(lengths):
        s = np.linspace(0, 1, n)[:, None]
        k = e % 2
        q = home + 0.15 * np.sin(2 * np.pi * (k + 1) * s + rng.uniform(0, 0.2, 7)) * np.array([1, 1, 0.5, 1, 0, 1, 0])
        eps.append({"q": q.astype(np.float32), "task": k, "e": e})
    index = 0
    rows_per_file = [eps[:3], eps[3:]]
    meta_rows = []
    for f, part in enumerate(rows_per_file):
        cols = {
            "observation.state": [],
            "action": [],
            "timestamp": [],
            "frame_index": [],
            "episode_index": [],
            "index": [],
            "task_index": [],
        }
        if ee:
            cols["observation.eef_pos"] = []
        for ep in part:
            e = ep["e"]
            n = len(ep["q"])
            cols["observation.state"] += ep["q"].tolist()
            cols["action"] += np.roll(ep["q"], -1, 0).tolist()
            if ee:
                cols["observation.eef_pos"] += (0.3 + 0.05 * ep["q"][:, :3]).tolist()
            cols["timestamp"] += (np.arange(n) / fps).tolist()
            cols["frame_index"] += list(range(n))
            cols["episode_index"] += [e] * n
            cols["index"] += list(range(index, index + n))
            cols["task_index"] += [ep["task"]] * n
            meta_rows.append(
                {
                    "episode_index": e,
                    "tasks": [tasks[ep["task"]]],
                    "length": n,
                    "data/chunk_index": 0,
                    "data/file_index": f,
                    "dataset_from_index": index,
                    "dataset_to_index": index + n,
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                }
            )
            if version != "v3.0":
                t = pa.table(
                    {
                        k: pa.array(
                            v[-n:],
                            type=pa.list_(pa.float32())
                            if k.startswith(("obs", "act"))
                            else (pa.float32() if k == "timestamp" else pa.int64()),
                        )
                        for k, v in cols.items()
                    }
                )
                path = root / "data" / "chunk-000" / f"episode_{e:06d}.parquet"
                path.parent.mkdir(parents=True, exist_ok=True)
                pq.write_table(t, path)
            index += n
        if version == "v3.0":
            t = pa.table(
                {
                    k: pa.array(
                        v,
                        type=pa.list_(pa.float32())
                        if k.startswith(("obs", "act"))
                        else (pa.float32() if k == "timestamp" else pa.int64()),
                    )
                    for k, v in cols.items()
                }
            )
            path = root / "data" / "chunk-000" / f"file-{f:03d}.parquet"
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(t, path)
    feats = {
        "observation.state": {"dtype": "float32", "shape": [7], "names": {"motors": names}},
        "action": {"dtype": "float32", "shape": [7], "names": {"motors": names}},
        **({"observation.eef_pos": {"dtype": "float32", "shape": [3], "names": ["x", "y", "z"]}} if ee else {}),
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        **{k: {"dtype": "int64", "shape": [1], "names": None} for k in ("frame_index", "episode_index", "index", "task_index")},
    }
    info = {
        "codebase_version": version,
        "robot_type": "reachy2021_left",
        "total_episodes": len(eps),
        "total_frames": index,
        "total_tasks": 2,
        "chunks_size": 1000,
        "fps": fps,
        "splits": {"train": f"0:{len(eps)}"},
        "data_path": DOC_DATA_PATH if version == "v3.0" else "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": None,
        "features": feats,
    }
    (root / "meta").mkdir(parents=True, exist_ok=True)
    (root / "meta" / "info.json").write_text(json.dumps(info))
    if version == "v3.0":
        (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(meta_rows), root / "meta/episodes/chunk-000/file-000.parquet")
        pq.write_table(pa.table({"task_index": [0, 1], "task": tasks}), root / "meta/tasks.parquet")
    else:
        (root / "meta/episodes.jsonl").write_text(
            "\n".join(json.dumps({k: r[k] for k in ("episode_index", "tasks", "length")}) for r in meta_rows)
        )
        (root / "meta/tasks.jsonl").write_text("\n".join(json.dumps({"task_index": i, "task": t}) for i, t in enumerate(tasks)))
    return root, eps


def test_third_party_dataset_imports_and_trains(tmp_path):
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    root, eps = _third_party(tmp_path / "theirs")
    r = cli("data", "import", root, "--urdf", URDF, "--tip-frame", TIP_FRAME, "--out", tmp_path / "mine.npz")
    assert r.exit_code == 0, r.output
    ds = load_dataset(tmp_path / "mine.npz")
    assert ds.labels == ["draw the letter a", "draw the letter b"] * 3
    assert ds.trajectories.shape == (6, 100, 3) and ds.joints.shape == (6, 100, 7)  # resampled to 100
    assert ds.commands is None  # joint-space actions are not tip targets
    assert ds.metadata["lerobot"]["resampled_from"] == [80, 90, 95, 100, 110, 120]
    with session(SimBackend()) as b:  # the tip of the episode of 100 frames, unresampled
        assert np.abs(b.arm.kin.fk(eps[3]["q"][42].astype(float)) - ds.trajectories[3, 42]).max() < 1e-5
    res = train(TrainConfig(preset="A", epochs=4, threads=1, rule=BPTTConfig(lr=1e-2)), ds)
    assert res.history.shape == (4, 1) and np.all(np.isfinite(res.history))
    # a named end-effector feature instead of kinematics, labels from a frame column
    root2, _ = _third_party(tmp_path / "theirs_ee", ee=True)
    ds2 = import_lerobot(root2, ee_key="observation.eef_pos", label_key="task_index", steps=50)
    assert ds2.trajectories.shape == (6, 50, 3) and ds2.labels == ["0", "1"] * 3


def test_v21_dataset_imports(tmp_path):
    root, eps = _third_party(tmp_path / "v21", version="v2.1")
    ds = import_lerobot(root, urdf=URDF, tip_frame=TIP_FRAME, steps=100)
    assert len(ds) == 6 and ds.labels[:2] == ["draw the letter a", "draw the letter b"]
    np.testing.assert_array_equal(ds.joints[3], eps[3]["q"])  # 100 frames: not resampled


# --- hostile folders: one clear error each ------------------------------------------------------
@pytest.fixture
def exported(recording, tmp_path):
    return export_lerobot(load_dataset(recording), tmp_path / "lr")


def _edit_info(root, **changes):
    info = json.loads((root / "meta/info.json").read_text())
    info.update(changes)
    (root / "meta/info.json").write_text(json.dumps(info))


def _rewrite_data(root, fn):
    path = root / DOC_DATA_PATH.format(chunk_index=0, file_index=0)
    pq.write_table(fn(pq.read_table(path)), path)


def _nan_ee(t):
    a = t["observation.ee_pos"].combine_chunks().flatten().to_numpy().copy()
    a[3 * 50 + 1] = np.nan
    i = t.column_names.index("observation.ee_pos")
    return t.set_column(i, "observation.ee_pos", pa.FixedSizeListArray.from_arrays(pa.array(a), 3))


def _slow_clock(t):
    i = t.column_names.index("timestamp")
    return t.set_column(i, "timestamp", pa.array((t["timestamp"].to_numpy() * 2).astype(np.float32)))


HOSTILE = {
    "missing meta": (lambda r: (r / "meta/info.json").unlink(), {}, "no meta/info.json"),
    "wrong version": (lambda r: _edit_info(r, codebase_version="v1.6"), {}, "codebase_version 'v1.6'"),
    "bad json": (lambda r: (r / "meta/info.json").write_text("{"), {}, "not valid JSON"),
    "no episodes index": (lambda r: shutil.rmtree(r / "meta/episodes"), {}, "meta/episodes"),
    "truncated parquet": (
        lambda r: (r / "data/chunk-000/file-000.parquet").write_bytes((r / "data/chunk-000/file-000.parquet").read_bytes()[:700]),
        {},
        "truncated or corrupt parquet",
    ),
    "NaN": (lambda r: _rewrite_data(r, _nan_ee), {}, "episode 1: feature 'observation.ee_pos' has NaN"),
    "missing feature": (lambda r: None, {"ee_key": "observation.tip"}, "no feature 'observation.tip'"),
    "wrong shape": (lambda r: None, {"ee_key": "observation.state"}, r"shape \[7\]; end-effector positions"),
    "different fps": (lambda r: _rewrite_data(r, _slow_clock), {}, "episodes of different fps"),
    "no ee at all": (
        lambda r: _edit_info(
            r,
            features={
                k: v for k, v in json.loads((r / "meta/info.json").read_text())["features"].items() if k != "observation.ee_pos"
            },
        ),
        {},
        "--ee-key",
    ),
    "fewer frames": (lambda r: _rewrite_data(r, lambda t: t.slice(0, 100)), {}, "episode 2: 20 frames in the data files"),
    "no tasks": (lambda r: (r / "meta/tasks.parquet").unlink(), {}, "tasks.parquet: missing"),
    "no tip frame": (lambda r: None, {"urdf": URDF, "tip_frame": "nowhere"}, "no frame 'nowhere'"),
}


@pytest.mark.parametrize("case", list(HOSTILE))
def test_hostile_folders(exported, case):
    spoil, kw, match = HOSTILE[case]
    spoil(exported)
    with pytest.raises(LeRobotError, match=match):
        import_lerobot(exported, **kw)


def test_hostile_folder_on_the_cli(exported, tmp_path):
    _edit_info(exported, codebase_version="v9.9")
    r = cli("data", "import", exported, "--out", tmp_path / "x.npz")
    assert r.exit_code == 2 and "codebase_version" in r.output and "Traceback" not in r.output


# --- Rerun's own LeRobot loader -----------------------------------------------------------------
def test_rerun_opens_the_export(recording, tmp_path):
    import rerun as rr
    from rerun.chunk import RrdReader

    ds = load_dataset(recording)
    out = export_lerobot(ds, tmp_path / "lr")
    rec = rr.RecordingStream("cernet-lerobot-test")
    rec.save(tmp_path / "lr.rrd")
    rec.log_file_from_path(out)
    rec.flush()
    del rec
    reader = RrdReader(tmp_path / "lr.rrd")
    episodes = {e.recording_id: e for e in reader.recordings() if e.recording_id.startswith("episode_")}
    assert set(episodes) == {f"episode_{k}" for k in range(3)}
    for k in range(3):
        series = {}
        for chunk in reader.store(store=episodes[f"episode_{k}"]).stream():
            if not chunk.is_static:
                rb = chunk.to_record_batch()
                series[str(chunk.entity_path)] = (rb.column("frame_index").to_numpy(), rb.column(rb.schema.names[-1]))
        frames, ee = series["/observation.ee_pos"]
        got = np.array(ee.to_pylist())[np.argsort(frames)]
        np.testing.assert_array_equal(got, ds.trajectories[k].astype(np.float64))
        assert "/observation.state" in series
