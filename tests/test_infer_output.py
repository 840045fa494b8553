"""What `cernet infer` says on a fresh model: the calibration's progress (or none, when `cernet train`
calibrated at its end), one table of accuracy and confidence, a line per trial with --verbose, the
queries that are the training takes again, and the paper's numbers only on the paper's protocol."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cernet_cli.cli import app

runner = CliRunner()


def _ok(*args, **env):
    r = runner.invoke(app, [str(a) for a in args], env={"COLUMNS": "200", "CERNET_PROGRESS_EVERY": "0", **env})
    assert r.exit_code == 0, r.output
    return r.output


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    """Three letters of 30 steps (tests/helpers.py), saved; a tiny model trained on them without the
    calibration at the end (a fresh model, as `cernet infer` finds it after `--no-calibrate`)."""
    from helpers import toy_dataset

    from cernet_cli.data.dataset import save_dataset

    root = tmp_path_factory.mktemp("infer_output")
    data = save_dataset(toy_dataset(), root / "toy.npz")
    _ok("train", "--data", data, "--preset", "A", "--epochs", 3, "--no-calibrate", "--out", root / "fresh", "--threads", 1)
    return root, data


def test_a_fresh_model_shows_the_calibration_and_then_starts_at_once(toy, tmp_path):
    root, data = toy
    model = root / "fresh"
    out = _ok("infer", "--model", model, "--from", data, "--json", tmp_path / "a.json")
    assert "calibrating recognition on the 3 training takes" in out and "once per model" in out
    # progress lines with an ETA, then the closing line, then what it fitted
    assert "calibration: fitting the confidence on 3 takes x 4 velocity weights:" in out and "ETA" in out
    assert "x 4 velocity weights: 120/120 in" in out and "calibrated recognition on 3 training demonstrations" in out
    assert list(model.glob("seed_*.recognition.json"))
    again = _ok("infer", "--model", model, "--from", data)
    assert "calibrating" not in again and "calibration:" not in again  # stored: the second infer starts at once


def test_train_calibrates_at_its_end_so_that_infer_starts_at_once(toy, tmp_path):
    _, data = toy
    out = _ok("train", "--data", data, "--preset", "A", "--epochs", 3, "--out", tmp_path / "m", "--json", tmp_path / "t.json")
    assert "recognition: calibrating the confidence on the training takes" in out and "x 4 velocity weights: 120/120 in" in out
    assert json.loads((tmp_path / "t.json").read_text())["calibration"].endswith("seed_00.recognition.json")
    first = _ok("infer", "--model", tmp_path / "m", "--from", data)
    assert "calibrating" not in first and "calibration:" not in first


def test_one_table_no_na_rows_and_no_paper_numbers_off_the_papers_protocol(toy, tmp_path):
    root, data = toy
    js = tmp_path / "a.json"
    out = _ok("infer", "--model", root / "fresh", "--from", data, "--json", js)
    for head in ("observed", "Top-1", "Top-2", "DTW-1NN Top-1", "ECE (floor)", "AUROC"):
        assert head in out
    for row in ("25%", "50%", "75%", "100%"):
        assert row in out
    assert "n/a" not in out and "Mann-Whitney" not in out  # 3 trials: no test, and no rows that say so
    assert "0.68" not in out and "paper (" not in out  # 3 classes of toy data: not the paper's protocol
    assert "Top-1/2 observed" not in out and "ECE ~" not in out  # the scattered lines are gone
    s = json.loads(js.read_text())
    assert s["trials"] == 3 and [r["fraction"] for r in s["calibration"]] == [0.25, 0.5, 0.75, 1.0]  # the JSON keeps all


def test_verbose_prints_a_line_per_trial(toy):
    root, data = toy
    out = _ok("infer", "--model", root / "fresh", "--from", data, "--verbose")
    for c in ("trial", "letter", "predicted", "p", "committed"):
        assert c in out
    rows = [l for l in out.splitlines() if "step " in l and "/30" in l]
    assert len(rows) == 3 and all(l.split("│")[2].strip() in "abc" for l in rows)  # letter column
    assert "reconstruction error (the paper's confidence signal" in out and "need 5 trials in each group" in out
    with_commit = _ok("infer", "--model", root / "fresh", "--from", data, "--verbose", "--commit-at", "0.99")
    assert "the first step p reached 0.99" in with_commit


def test_queries_that_are_the_training_takes_are_named(toy, tmp_path):
    from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset

    root, data = toy
    ds = load_dataset(data)
    js = tmp_path / "c.json"
    out = " ".join(_ok("infer", "--model", root / "fresh", "--from", data, "--json", js).split())
    assert "all 3 of the 3 queries are (near-)copies of the model's training takes" in out
    assert json.loads(js.read_text())["training_copies"]["n"] == 3
    rng = np.random.default_rng(0)
    mixed = ds.trajectories.copy()
    mixed[1:] += rng.normal(0, 0.01, mixed[1:].shape)  # two new takes, one the same again
    f = save_dataset(Dataset(mixed, ds.labels, ds.dt, {"source": "mixed"}), tmp_path / "mixed.npz")
    out = " ".join(_ok("infer", "--model", root / "fresh", "--from", f, "--json", js).split())
    assert "1 of the 3 queries is (near-)copies" in out and json.loads(js.read_text())["training_copies"]["take"] == [0, -1, -1]


def test_near_copies_by_the_farthest_step():
    from cernet_cli.data.provenance import near_copies

    def takes(T):
        t = np.linspace(0, 1, T)
        return np.stack([np.stack([np.cos(6 * t + k), np.sin(6 * t + k), 0 * t], -1) * 0.1 for k in range(3)])

    x = takes(50)
    of, tol = near_copies(np.concatenate([x[[2]] + 1e-4, x[[0]] + 0.02]), x)  # a copy, a shifted take
    assert list(of) == [2, -1] and 0 < tol < 0.02
    assert list(near_copies(takes(40)[[1]], x)[0]) == [1]  # the same take sampled at 40 steps


def test_the_papers_numbers_only_on_the_papers_letters():
    from types import SimpleNamespace

    from cernet_cli.data.provenance import PAPER_LETTERS_SHA256, trained_on_paper_letters

    letters = list("abcdefghijklmnopqrstuvwxyz")
    assert trained_on_paper_letters(SimpleNamespace(meta={"data": {"sha256": PAPER_LETTERS_SHA256}}, classes=letters))
    assert not trained_on_paper_letters(SimpleNamespace(meta={"data": {"sha256": "0" * 64}}, classes=letters))
    assert not trained_on_paper_letters(SimpleNamespace(meta={"data": {"sha256": PAPER_LETTERS_SHA256}}, classes=letters[:3]))


def test_the_paper_letters_hash_is_that_of_the_papers_file(shared):
    from cernet_cli.data.dataset import content_hash, import_raw_npy
    from cernet_cli.data.provenance import PAPER_LETTERS_SHA256

    assert content_hash(import_raw_npy(shared / "data" / "reachy_alphabet_26x100x3.npy")) == PAPER_LETTERS_SHA256


def test_evaluate_names_data_that_are_the_training_takes(toy, tmp_path):
    root, data = toy
    js = tmp_path / "e.json"
    args = ("evaluate", "--runs", root / "fresh", "--data", data, "--no-dmp", "--perturb", "none", "--out", tmp_path / "r")
    out = " ".join(_ok(*args, "--json", js).split())
    assert "fresh: all 3 of the 3 takes of --data are (near-)copies of the model's training takes" in out
    assert json.loads(js.read_text())["training_copies"][str(root / "fresh")]["n"] == 3
