"""`cernet infer`: simulated trials, --from FILE, live on the sim backend, outputs and errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cernet_cli.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def model(paper_aco):
    """A small preset-D model on 3 letters (saved with the paper data as its source; conftest)."""
    return paper_aco[0]


FAST = ["--iters", "2", "--every", "10", "--window", "20"]


def test_sim_letter_trials_outputs(model, tmp_path):
    out, js = tmp_path / "run", tmp_path / "run.json"
    r = runner.invoke(
        app,
        [
            "infer",
            "--model",
            str(model / "model"),
            "--backend",
            "sim",
            "--letter-trials",
            "2",
            "--optimizer",
            "adam",
            "--alpha-c",
            "0.1",
            "--out",
            str(out),
            "--json",
            str(js),
            *FAST,
        ],
    )
    assert r.exit_code == 0, r.output
    s = json.loads(js.read_text())
    assert s["trials"] == 6 and 0 <= s["top1"] <= s["top2"] <= 1
    assert [a["fraction"] for a in s["accuracy_vs_fraction"]] == [0.25, 0.5, 0.75, 1.0]
    assert np.sum(s["confusion"]["matrix"]) == 6
    assert set(s["confidence"]["groups"]) == {"top1_correct", "top2_correct", "incorrect"}
    assert "top1_vs_incorrect" in s["confidence"]["mann_whitney_u"]
    assert [d["fraction"] for d in s["dtw_nn"]] == [0.25, 0.5, 0.75, 1.0]
    z = np.load(out / "trials.npz")
    assert z["C"].shape == (6, 3) and z["C_history"].shape == (6, 100, 3) and z["mse"].shape == (6,)
    assert list(z["labels"]) == list("aaccoo") and set(z["top1"]) <= set("aco")
    for f in ("confusion.png", "mse_boxplot.png", "accuracy_vs_fraction.png", "reliability.png"):  # synthesis: p(class)
        assert (out / f).read_bytes()[:4] == b"\x89PNG"
    assert "Top-1" in r.output


def test_from_file_with_and_without_labels(model, tmp_path):
    from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset

    ds = load_dataset(model / "train.npz")
    js = tmp_path / "a.json"
    r = runner.invoke(
        app, ["infer", "--model", str(model / "model"), "--from", str(model / "train.npz"), "--no-dtw", "--json", str(js), *FAST]
    )
    assert r.exit_code == 0, r.output
    assert json.loads(js.read_text())["trials"] == 3
    unl = save_dataset(Dataset(ds.trajectories, ["x1", "x2", "x3"]), tmp_path / "unlabelled.npz")
    r = runner.invoke(app, ["infer", "--model", str(model / "model"), "--from", str(unl), "--json", str(js), *FAST])
    assert r.exit_code == 0, r.output
    s = json.loads(js.read_text())
    assert "top1" not in s and [p["label"] for p in s["per_trial"]] == ["x1", "x2", "x3"]
    assert all(p["top1"] in "aco" for p in s["per_trial"])


def test_live_on_sim(model, tmp_path):
    js = tmp_path / "live.json"
    r = runner.invoke(
        app,
        [
            "infer",
            "--model",
            str(model / "model"),
            "--backend",
            "sim",
            "--live",
            "--letters",
            "o",
            "--optimizer",
            "adam",
            "--json",
            str(js),
            "--out",
            str(tmp_path / "live"),
            *FAST,
        ],
    )
    assert r.exit_code == 0, r.output
    s = json.loads(js.read_text())
    assert s["steps"] == 100 and len(s["top3"]) == 3 and s["top1"] in "aco" and s["step_ms_p99"] > 0
    z = np.load(tmp_path / "live" / "live.npz")
    assert z["observed"].shape == (100, 3) and z["C_history"].shape == (100, 3)


def flat(r):
    return " ".join(r.output.split())


def test_bad_input_is_one_clear_error(model, tmp_path):
    r = runner.invoke(app, ["infer", "--model", str(tmp_path / "nope")])
    assert r.exit_code == 2 and "no such model" in flat(r)
    r = runner.invoke(app, ["infer", "--model", str(model / "model"), "--from", str(tmp_path / "missing.npz")])
    assert r.exit_code == 2 and "no such file" in flat(r)
    r = runner.invoke(app, ["infer", "--model", str(model / "model"), "--letters", "q"])
    assert r.exit_code == 2 and "unknown class" in flat(r)
    r = runner.invoke(app, ["infer", "--model", str(model / "model"), "--optimizer", "lbfgs"])
    assert r.exit_code != 0


def test_renamed_options_are_refused_with_one_line_naming_the_new_one(tmp_path):
    """--reference (what the simulated person draws) is --person-draws, --recipe is --settings (the
    old name 'reference' of the release settings is 'release'): one line, exit 2, before the model is read."""
    none = ["infer", "--model", str(tmp_path / "none")]
    for old, line in (
        (["--reference", "builtin"], "error: --reference is now --person-draws: --person-draws builtin"),
        (["--recipe", "reference"], "error: --recipe is now --settings: --settings release"),
        (["--recipe", "paper"], "error: --recipe is now --settings: --settings paper"),
    ):
        r = runner.invoke(app, [*none, *old])
        assert r.exit_code == 2 and [x for x in r.output.splitlines() if x.strip()] == [line], r.output
    r = runner.invoke(app, ["infer", "--help"], env={"COLUMNS": "200"})
    assert "--person-draws" in r.output and "--settings" in r.output
    assert "--reference" not in r.output and "--recipe" not in r.output


def test_person_draws_is_what_the_simulated_person_draws(model, tmp_path):
    js = tmp_path / "b.json"
    args = ["infer", "--model", str(model / "model"), "--letter-trials", "1", "--letters", "a", "--no-dtw", "--json", str(js)]
    r = runner.invoke(app, [*args, "--person-draws", "builtin", *FAST])
    assert r.exit_code == 0, r.output
    assert json.loads(js.read_text())["trials"] == 1
    r = runner.invoke(app, [*args, "--person-draws", str(tmp_path / "missing.npz"), *FAST])
    assert r.exit_code == 2 and "missing.npz" in flat(r)
