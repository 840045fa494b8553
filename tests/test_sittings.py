"""Every take knows when it was recorded: `cernet record` stores each take's wall clock and its
sitting (a resumed recording is a new one), LeRobot export and import carry both, and calibration
scores a take against the other sittings' takes only where the training file holds several."""

from __future__ import annotations

import json
from datetime import datetime

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import torch
from typer.testing import CliRunner

from cernet_backends.sim import SimBackend
from cernet_cli.cli import app
from cernet_cli.data.dataset import Dataset, DatasetError, load_dataset, save_dataset
from cernet_cli.data.lerobot import LeRobotError, export_lerobot, import_lerobot
from cernet_cli.data.provenance import next_sitting, take_sittings
from cernet_cli.experiments.record import RecordOptions, record
from cernet_cli.inference import calibration as Cal
from cernet_cli.inference import hypotheses as Hyp
from cernet_cli.inference.config import InferConfig
from cernet_cli.inference.costs import batch_costs
from cernet_cli.robot.loop import session

EPISODES = "meta/episodes/chunk-000/file-000.parquet"


def _ref(K=4, T=30):
    t = np.linspace(0, 1, T)[:, None]
    base = np.array([0.3, 0.2, -0.4])
    return Dataset(
        np.stack([base + np.hstack([0.08 * t, 0.03 * np.sin(6 * t * (k + 1)), 0 * t]) for k in range(K)]), list("abcd"[:K])
    )


def _record(out, letters, repeats=1):
    with session(SimBackend(variation="low")) as b:
        return record(b, letters, steps=30, out=out, person_draws=_ref(), options=RecordOptions(repeats=repeats))


def _times(ds):
    return [datetime.fromisoformat(r["recorded_at"]) for r in ds.takes]


@pytest.fixture(scope="module")
def two_sittings(tmp_path_factory):
    """A recording of a and b twice each, then resumed for c twice: sittings 0 and 1."""
    d = tmp_path_factory.mktemp("rec")
    first = _record(d, "ab", repeats=2)
    second = _record(d, "abc", repeats=2)
    return d / "demonstrations.npz", first, second


# --- cernet record ------------------------------------------------------------------------------
def test_a_resumed_recording_is_a_new_sitting(two_sittings):
    path, first, second = two_sittings
    ds = load_dataset(path)
    assert ds.labels == list("aabbcc")
    assert [r["sitting"] for r in ds.takes] == [0, 0, 0, 0, 1, 1]
    assert take_sittings(ds).tolist() == [0, 0, 0, 0, 1, 1] and next_sitting(ds) == 2
    assert first.summary()["sitting"] == 0 and second.summary()["sitting"] == 1
    assert [s["sitting"] for s in ds.metadata["sessions"]] == [0, 1]


def test_take_times_are_increasing_iso_strings_with_a_time_zone(two_sittings):
    ds = load_dataset(two_sittings[0])
    assert all(isinstance(r["recorded_at"], str) for r in ds.takes)
    times = _times(ds)
    assert all(t.tzinfo is not None and t.utcoffset() is not None for t in times)
    assert all(a < b for a, b in zip(times, times[1:]))  # in the order they were recorded, across sittings


def test_a_third_session_is_sitting_2(two_sittings, tmp_path):
    path = tmp_path / "demonstrations.npz"
    path.write_bytes(two_sittings[0].read_bytes())
    res = _record(tmp_path, "abcd", repeats=2)
    ds = load_dataset(path)
    assert res.sitting == 2 and take_sittings(ds).tolist() == [0, 0, 0, 0, 1, 1, 2, 2]


def test_an_old_file_without_records_reads_as_sitting_0_with_no_time(tmp_path):
    old = _ref(1)  # no robot or frame: resumed on any
    save_dataset(old, tmp_path / "demonstrations.npz")
    assert take_sittings(load_dataset(tmp_path / "demonstrations.npz")).tolist() == [0]
    res = _record(tmp_path, "ab")
    ds = load_dataset(tmp_path / "demonstrations.npz")
    assert res.sitting == 1 and ds.labels == ["a", "b"]
    assert ds.takes[0] == {"recorded_at": None, "sitting": 0}
    assert ds.takes[1]["sitting"] == 1 and datetime.fromisoformat(ds.takes[1]["recorded_at"]).tzinfo is not None


def test_a_fresh_recording_starts_at_sitting_0(two_sittings, tmp_path):
    (tmp_path / "demonstrations.npz").write_bytes(two_sittings[0].read_bytes())
    with session(SimBackend(variation="low")) as b:
        res = record(b, "a", steps=30, out=tmp_path, person_draws=_ref(), options=RecordOptions(resume=False))
    assert res.sitting == 0 and take_sittings(res.dataset).tolist() == [0]


def test_a_sitting_that_is_no_whole_number_is_one_line():
    for bad in (-1, 1.5, "two", True):
        ds = Dataset(_ref(1).trajectories, ["a"], takes=[{"sitting": bad}])
        with pytest.raises(DatasetError, match="take 0 has sitting .*whole number >= 0"):
            take_sittings(ds, "x.npz")


def test_record_json_says_the_sitting(tmp_path):
    save_dataset(_ref(), tmp_path / "ref.npz")
    args = ["record", "--backend", "sim", "--letters", "a", "--steps", "30", "--countdown", "0"]
    args += ["--person-draws", str(tmp_path / "ref.npz"), "--out", str(tmp_path / "rec")]
    for sitting in (0, 1):
        r = CliRunner().invoke(app, [*args, "--repeats", str(sitting + 1), "--json", str(tmp_path / "s.json")])
        assert r.exit_code == 0, r.output
        assert json.loads((tmp_path / "s.json").read_text())["sitting"] == sitting


# --- LeRobot ------------------------------------------------------------------------------------
def test_lerobot_round_trip_keeps_times_and_sittings(two_sittings, tmp_path):
    ds = load_dataset(two_sittings[0])
    out = export_lerobot(ds, tmp_path / "lr")
    episodes = pq.read_table(out / EPISODES)
    assert episodes.schema.field("recorded_at").type == pa.string() and episodes.schema.field("sitting").type == pa.int64()
    assert episodes["sitting"].to_pylist() == [0, 0, 0, 0, 1, 1]
    back = import_lerobot(out)
    assert back.takes == [{"recorded_at": r["recorded_at"], "sitting": r["sitting"]} for r in ds.takes]
    assert take_sittings(back).tolist() == take_sittings(ds).tolist()


def test_lerobot_without_them_imports_as_one_sitting(tmp_path):
    out = export_lerobot(_ref(3), tmp_path / "lr")  # no take records: no such columns
    assert not {"recorded_at", "sitting"} & set(pq.read_table(out / EPISODES).column_names)
    back = import_lerobot(out)
    assert back.takes is None and take_sittings(back).tolist() == [0, 0, 0]


def test_lerobot_v21_episodes_carry_them(two_sittings, tmp_path):
    """A v2.1 folder's episodes.jsonl with the two fields (and one episode without any)."""
    out = export_lerobot(load_dataset(two_sittings[0]), tmp_path / "lr")
    back = import_lerobot(out)
    rows = pq.read_table(out / EPISODES).to_pylist()
    _as_v21(out, rows, lambda i, e: {} if i == 5 else {"recorded_at": e["recorded_at"], "sitting": e["sitting"]})
    v21 = import_lerobot(out)
    assert v21.takes[:5] == back.takes[:5] and v21.takes[5] == {"recorded_at": None, "sitting": 0}


def _as_v21(root, rows, extra):
    """Rewrite an exported v3.0 folder's index as v2.1 (tasks.jsonl, episodes.jsonl, one data file
    per episode) with ``extra(i, row)`` in each episode line."""
    info = json.loads((root / "meta/info.json").read_text())
    info.update(codebase_version="v2.1", data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet")
    (root / "meta/info.json").write_text(json.dumps(info))
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    for i, e in enumerate(rows):
        ep = data.filter(pc.equal(data["episode_index"], i))
        pq.write_table(ep, root / f"data/chunk-000/episode_{i:06d}.parquet")
    lines = [{"episode_index": i, "tasks": e["tasks"], "length": e["length"], **extra(i, e)} for i, e in enumerate(rows)]
    (root / "meta/episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pylist()
    (root / "meta/tasks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in tasks))


@pytest.mark.parametrize(
    "column, values, match",
    [
        ("sitting", pa.array([0, 0, -1, 0, 1, 1], pa.int64()), "episode 2: sitting -1 is not a whole number >= 0"),
        ("sitting", pa.array([0, 0, 0.5, 0, 1, 1], pa.float64()), "episode 2: sitting 0.5 is not"),
        ("recorded_at", pa.array(["2026-01-01T10:00:00+01:00"] * 5 + ["yesterday"]), "episode 5: recorded_at 'yesterday'"),
    ],
)
def test_lerobot_refuses_a_bad_time_or_sitting(two_sittings, tmp_path, column, values, match):
    out = export_lerobot(load_dataset(two_sittings[0]), tmp_path / "lr")
    t = pq.read_table(out / EPISODES)
    pq.write_table(t.set_column(t.column_names.index(column), column, values), out / EPISODES)
    with pytest.raises(LeRobotError, match=match):
        import_lerobot(out)
    r = CliRunner().invoke(app, ["data", "import", str(out), "--out", str(tmp_path / "x.npz")])
    assert r.exit_code == 2 and "Traceback" not in r.output and not (tmp_path / "x.npz").exists()


# --- calibration: leave one sitting out --------------------------------------------------------
def _mem(K=2, T=30):
    from cernet_cli.model.memory import MotorMemory
    from cernet_cli.model.network import CERNet, ModelConfig

    net = CERNet(ModelConfig.from_preset("D", n_classes=K), 1, generator=torch.Generator().manual_seed(1))
    return MotorMemory(net, {"classes": list("abcd"[:K]), "scaler": {"lo": -0.5, "hi": 0.5}, "steps": T})


def _takes(sittings, labels, T=30, seed=0):
    """Hand-made takes: each class a curve, each take a little different (metres)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)
    out = []
    for label in labels:
        k = "abcd".index(label) + 1
        wobble = rng.normal(0, 0.004, 3)
        out.append(np.stack([0.1 * np.cos(k * t) + wobble[0], 0.1 * np.sin(2 * k * t) + wobble[1], 0.02 * t + wobble[2]], -1))
    return Dataset(np.stack(out), labels, 0.05, {"source": "hand-made"}, takes=[{"sitting": s} for s in sittings])


def test_leave_sitting_out_mask_by_hand():
    """Takes a0 a1 b0 (sitting 0), a2 b1 (sitting 1), c0 c1 (sitting 0 only): a and b are scored
    against the other sitting's takes; c, only in sitting 0, keeps the rule of one sitting."""
    mem = _mem(K=3)
    labels, sittings = list("aabab") + ["c", "c"], [0, 0, 0, 1, 1, 0, 0]
    cls = np.array(mem.class_ids(labels))
    B = len(labels)
    hyp = Hyp.Hypotheses(mem, np.eye(3)[cls], cls, 30, InferConfig(velocity_weight=2.0), kind="demos")
    own = np.eye(B, dtype=bool)  # every class here has several takes: each take's own is left out
    got = Cal.leave_sitting_out(hyp, cls, sittings, own)
    same_ab = [0, 1, 2]  # sitting 0's takes of a and b (classes with takes in sitting 1 too)
    want = own.copy()
    for i in (0, 1, 2):
        want[i, same_ab] = True
    want[3, [3, 4]] = want[4, [3, 4]] = True  # sitting 1's takes of a and b
    np.testing.assert_array_equal(got, want)
    assert Cal.leave_sitting_out(hyp, cls, [0] * B, own) is own  # one sitting: as it was
    assert Cal.leave_sitting_out(hyp, cls, None, own) is own


def test_a_calibration_take_is_scored_against_the_other_sittings_takes_only():
    """Each take's class costs in the calibration equal those against hypotheses made of the
    other sitting's takes alone (and differ from the one-sitting rule's)."""
    mem = _mem()
    ds = _takes([0, 0, 0, 0, 1, 1, 1, 1], list("aabbaabb"))
    cls = np.array(mem.class_ids(ds.labels))
    x = ds.trajectories.astype(np.float64)
    demo_C = np.eye(2)[cls] + np.random.default_rng(1).normal(0, 0.3, (8, 2))
    cal = Cal.Calibration(1.0, demo_C, ds.labels, steps=30)
    cfg = InferConfig(velocity_weight=2.0)
    sit = take_sittings(ds)
    _, costs, truth = Cal.calibration_costs(mem, cfg, cal, x, cls, Cal.CalibrationFit(), sittings=sit)
    _, one, _ = Cal.calibration_costs(mem, cfg, cal, x, cls, Cal.CalibrationFit())
    assert len(truth) == 8 and truth.tolist() == cls.tolist()  # every take scored once, as it is
    for i in range(8):
        other = np.flatnonzero(sit != sit[i])
        by_hand = batch_costs(
            Hyp.Hypotheses(mem, demo_C[other], cls[other], 30, cfg, kind="demos"), mem.scaler.to_norm(x[i : i + 1])
        )
        np.testing.assert_allclose(costs[i], by_hand[0], rtol=1e-12)
    assert not np.allclose(costs, one)


def test_one_sitting_calibration_is_what_it_was_and_two_say_so():
    """find_calibration on a file of one sitting equals the one on the same takes with the records
    removed, bit for bit; a file of two records the rule, and the log line says it."""
    mem = _mem()
    labels = list("aabbaabb")
    cfg = InferConfig(velocity_weight=2.0)

    def fit(ds):
        lines = []
        cal, why = Cal.find_calibration(mem, cfg, ds, save=False, log=lines.append)
        assert why is None
        return cal, lines

    bare = _takes([0] * 8, labels)
    bare.takes = None
    plain, _ = fit(bare)
    for same in ([0] * 8, [3] * 8):
        cal, lines = fit(_takes(same, labels))
        assert json.dumps(cal.to_json()) == json.dumps(plain.to_json())
        assert cal.fitted_with["sitting_rule"] == "one sitting" and cal.fitted_with["sittings"] == 1
        assert "one sitting" in lines[0]
    two, lines = fit(_takes([0, 0, 0, 0, 1, 1, 1, 1], labels))
    assert two.fitted_with["sitting_rule"] == "leave one sitting out" and two.fitted_with["sittings"] == 2
    assert "leave one sitting out of 2" in lines[0] and Cal.describe_sittings(two) == "leave one sitting out of 2"
    assert two.fitted_with["rule"] == plain.fitted_with["rule"]  # still the leave-own-demo-out fit, less its sitting
    assert Cal.describe_sittings(Cal.Calibration(1.0)) == "one sitting"  # stored before sittings
