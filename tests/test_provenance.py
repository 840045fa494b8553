"""The data a model was trained on (issue 23 item 1, issue 27 item 9): found by the path and
content hash stored at training, never by the metadata's source text; every user flow with no
flags is calibrated; gone, changed or decoy data gives one yellow line and `calibrated: false`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset
from cernet_cli.data.provenance import resolve
from cernet_cli.model.memory import load_model

PBD = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "pbdlib_2Dletters"
STEPS = 30


def cli(*args):
    from cernet_cli.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


def ok(*args):
    r = cli(*args)
    assert r.exit_code == 0, r.output
    return r


def train(data, out, *extra):
    """`cernet train` with no recognition flag, tiny (preset A, a few epochs), without the calibration
    at its end: `cernet infer` finds (or misses) the training data and calibrates itself."""
    ok("train", "--data", data, "--out", out, "--preset", "A", "--epochs", 3, "--no-calibrate", *extra)
    return out


def infer(model, tmp_path, *extra):
    """`cernet infer --model M` (plus ``extra``) -> (its --json summary, the output)."""
    js = tmp_path / f"infer_{len(list(tmp_path.glob('infer_*.json')))}.json"
    r = ok("infer", "--model", model, "--json", js, "--no-dtw", *extra)
    return json.loads(js.read_text()), r.output


def uncalibrated_lines(output: str) -> list[str]:
    return [l for l in output.splitlines() if "uncalibrated" in l]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """`cernet record --backend sim` of three short letters, two takes each."""
    d = tmp_path_factory.mktemp("rec")
    ds = load_dataset("builtin").select(list("abc"))
    idx = np.linspace(0, ds.steps - 1, STEPS).round().astype(int)
    save_dataset(Dataset(ds.trajectories[:, idx], ds.labels, ds.dt, {"source": "ref"}), d / "ref.npz")
    ok(
        "record",
        "--backend",
        "sim",
        "--letters",
        "abc",
        "--steps",
        STEPS,
        "--repeats",
        2,
        "--countdown",
        0,
        "--person-draws",
        d / "ref.npz",
        "--out",
        d / "rec",
    )
    return d / "rec" / "demonstrations.npz"


def assert_calibrated(s, output, demos: bool):
    assert s["calibrated"] is True and "uncalibrated_reason" not in s, output
    assert not uncalibrated_lines(output)
    assert s["temperature"] != 1.0 and np.isfinite(s["temperature"])  # fitted, not the default
    assert s["hypotheses"]["kind"] == ("demos" if demos else "onehot")


# --- every user flow, no flags: calibrated -------------------------------------------------------
def test_recorded_file_flow_is_calibrated(recorded, tmp_path):
    m = train(recorded, tmp_path / "m")
    assert load_model(m).meta["data"]["source"] == "cernet record --backend sim"  # a text, not a path
    s, out = infer(m, tmp_path, "--from", recorded)
    assert_calibrated(s, out, demos=True)  # two takes per letter: one hypothesis per take
    assert (m / "seed_00.recognition.json").is_file()
    # issue 27 item 12: `cernet evaluate --runs` on a run that `cernet infer` calibrated
    from cernet_cli.training.runs import load_run

    load_run(m)  # seed_00.recognition.json is not a checkpoint config
    r = cli("evaluate", "--runs", m, "--data", recorded, "--no-dmp", "--perturb", "none", "--out", tmp_path / "ev")
    assert r.exit_code == 0, r.output
    assert "not a readable checkpoint config" not in r.output


def test_reference_rule_flow_is_calibrated(recorded, tmp_path):
    m = train(recorded, tmp_path / "m", "--rule", "release")
    d = load_model(m).meta["data"]
    assert d["path"] == str(recorded.resolve()) and d["sha256"]
    s, out = infer(m, tmp_path, "--from", recorded)
    assert_calibrated(s, out, demos=True)


def test_builtin_flow_is_calibrated(tmp_path):
    m = train("builtin", tmp_path / "m", "--epochs", 1)
    assert resolve(load_model(m)).where == "builtin"
    s, out = infer(m, tmp_path, "--letter-trials", 1, "--letters", "ab")
    assert_calibrated(s, out, demos=False)


def test_free_text_source_flow_is_calibrated(recorded, tmp_path):
    ds = load_dataset(recorded)
    ds.metadata["source"] = "my own handwriting, Tuesday evening, pen 2"
    f = save_dataset(ds, tmp_path / "mine.npz")
    m = train(f, tmp_path / "m")
    s, out = infer(m, tmp_path, "--from", f)
    assert_calibrated(s, out, demos=True)


@pytest.mark.skipif(not PBD.is_dir(), reason="../shared/data/pbdlib_2Dletters not found")
def test_pbdlib_import_flow_is_calibrated(tmp_path):
    ok("data", "import", PBD, "--letters", "abc", "--steps", STEPS, "--out", tmp_path / "pbd.npz")
    ds = load_dataset(tmp_path / "pbd.npz")
    few = ds.select(list("abc"))
    keep = [i for i, l in enumerate(few.labels) if few.labels[:i].count(l) < 2]  # 2 takes per letter
    f = save_dataset(Dataset(few.trajectories[keep], [few.labels[i] for i in keep], few.dt, few.metadata), tmp_path / "pbd2.npz")
    m = train(f, tmp_path / "m")
    s, out = infer(m, tmp_path, "--from", f)
    assert_calibrated(s, out, demos=True)


def test_lerobot_import_flow_is_calibrated(recorded, tmp_path):
    ok("data", "export", recorded, "--format", "lerobot", "--out", tmp_path / "lr")
    ok("data", "import", tmp_path / "lr", "--out", tmp_path / "lr.npz")
    assert load_dataset(tmp_path / "lr.npz").metadata["source"].startswith("lerobot:")
    m = train(tmp_path / "lr.npz", tmp_path / "m")
    s, out = infer(m, tmp_path, "--from", tmp_path / "lr.npz")
    assert_calibrated(s, out, demos=True)


# --- gone, changed, decoy: one yellow line, calibrated: false ----------------------------------
@pytest.fixture
def own(recorded, tmp_path):
    """A model trained on its own copy of the recording (tmp_path/data/train.npz)."""
    f = tmp_path / "data" / "train.npz"
    f.parent.mkdir()
    shutil.copy(recorded, f)
    return train(f, tmp_path / "m"), f


def _assert_uncalibrated(s, out, why):
    lines = uncalibrated_lines(out)
    assert len(lines) == 1, out
    assert why in lines[0] and "--calibrate" in lines[0]
    assert s["calibrated"] is False and why in s["uncalibrated_reason"]
    assert s["temperature"] == 1.0 and s["hypotheses"]["kind"] == "onehot"


def test_moved_training_file_is_uncalibrated(own, recorded, tmp_path):
    m, f = own
    f.rename(tmp_path / "elsewhere.npz")
    s, out = infer(m, tmp_path, "--from", recorded)
    _assert_uncalibrated(s, out, "not on disk")
    assert not (m / "seed_00.recognition.json").exists()
    # --calibrate DATA, as the line says, calibrates it
    s, out = infer(m, tmp_path, "--from", recorded, "--calibrate", tmp_path / "elsewhere.npz")
    assert s["calibrated"] is True and not uncalibrated_lines(out)


def test_changed_training_file_is_uncalibrated(own, recorded, tmp_path):
    m, f = own
    ds = load_dataset(f)
    save_dataset(Dataset(ds.trajectories + 0.01, ds.labels, ds.dt, ds.metadata), f)
    s, out = infer(m, tmp_path, "--from", recorded)
    _assert_uncalibrated(s, out, "has changed")


def test_decoy_with_the_source_name_is_not_used(recorded, tmp_path, monkeypatch):
    """Issue 27 item 9: the training file deleted, an unrelated ./decoy.npz named as the source."""
    monkeypatch.chdir(tmp_path)
    ds = load_dataset(recorded)
    ds.metadata["source"] = "decoy.npz"
    f = save_dataset(ds, tmp_path / "data" / "decoy.npz")
    m = train(f, tmp_path / "m")
    f.unlink()
    other = Dataset(ds.trajectories[:, ::-1].copy(), ds.labels, ds.dt, {"source": "decoy.npz"})
    save_dataset(other, tmp_path / "decoy.npz")  # in the current folder
    save_dataset(other, m / "decoy.npz")  # and beside the model, the same name
    s, out = infer(m, tmp_path, "--from", recorded)
    assert s["calibrated"] is False and len(uncalibrated_lines(out)) == 1, out
    assert not (m / "seed_00.recognition.json").exists()  # nothing fitted on the decoy, nothing to reuse
    s, out = infer(m, tmp_path, "--from", recorded)
    assert s["calibrated"] is False


def test_run_folder_moved_with_its_data_is_found(recorded, tmp_path):
    """The same file name in the model's folder, with the stored hash, is the training data."""
    f = tmp_path / "m0" / "train.npz"
    f.parent.mkdir()
    shutil.copy(recorded, f)
    train(f, tmp_path / "m0" / "run")
    shutil.move(tmp_path / "m0", tmp_path / "moved")
    shutil.copy(tmp_path / "moved" / "train.npz", tmp_path / "moved" / "run" / "train.npz")
    r = resolve(load_model(tmp_path / "moved" / "run"))
    assert r.found and r.where == str(tmp_path / "moved" / "run" / "train.npz")


def test_calibrating_on_other_classes_is_one_line(own, recorded, tmp_path):
    m, _ = own
    ds = load_dataset(recorded).select(list("ab"))
    save_dataset(Dataset(ds.trajectories, ["a", "z"] * (len(ds) // 2), ds.dt, {}), tmp_path / "az.npz")
    r = cli("infer", "--model", m, "--from", recorded, "--calibrate", tmp_path / "az.npz")
    assert r.exit_code == 2, r.output
    lines = [l for l in r.output.splitlines() if l.strip()]
    assert len(lines) == 1 and "lacks 'bc'" in lines[0] and "'z' is not a class" in lines[0], r.output
    assert "Traceback" not in r.output


def test_old_model_with_only_a_source_text_is_not_resolved(own, tmp_path, monkeypatch):
    m, f = own
    meta = json.loads((m / "seed_00.json").read_text())
    meta["data"] = {"source": str(f), "n": 6}  # an older model: the source names the file
    (m / "seed_00.json").write_text(json.dumps(meta))
    r = resolve(load_model(m))
    assert not r.found and "content hash" in r.reason
