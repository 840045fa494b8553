"""Every script in examples/ runs (``--quick``) and prints what it promises."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(name: str, *args: str, env: dict | None = None) -> str:
    r = subprocess.run(
        [sys.executable, str(EXAMPLES / name), "--quick", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=EXAMPLES.parent,
        env=env,
    )
    assert r.returncode == 0, f"{name} failed:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def cli(*args) -> str:
    from typer.testing import CliRunner

    from cernet_cli.cli import app

    r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return r.output


def test_every_example_is_tested():
    assert {p.name for p in EXAMPLES.glob("*.py")} == {"train_and_generate.py", "infer_from_recording.py", "custom_backend.py"}


def _progress_env():
    return {**os.environ, "CERNET_PROGRESS_EVERY": "0"}  # a plain progress line at every update


@pytest.fixture(scope="module")
def abc(tmp_path_factory):
    from cernet_cli.data.dataset import load_dataset, save_dataset

    root = tmp_path_factory.mktemp("examples")
    return root, save_dataset(load_dataset("builtin").select("abc"), root / "abc.npz")


def test_train_and_generate_equals_the_cli_on_the_same_seed(abc, tmp_path, monkeypatch):
    """--quick is `cernet train --preset A --epochs 60` then `cernet generate --backend sim`: the
    same defaults (the lr too), the same progress lines, the same numbers."""
    import json

    root, data = abc
    out = run("train_and_generate.py", "--data", str(data), "--out", str(tmp_path / "ex"), env=_progress_env())
    monkeypatch.setenv("CERNET_PROGRESS_EVERY", "0")
    said = cli("train", "--data", data, "--preset", "A", "--epochs", 60, "--out", tmp_path / "cli")
    for line in ("train: 60/60 in", "projected: 60 epochs in about", "ETA"):  # the CLI's progress, in both
        assert line in out and line in said, (line, out)
    ex_cfg = json.loads((tmp_path / "ex" / "seed_00.json").read_text())
    cli_cfg = json.loads((tmp_path / "cli" / "seed_00.json").read_text())
    assert ex_cfg["min_loss"] == cli_cfg["min_loss"] and ex_cfg["best_epoch"] == cli_cfg["best_epoch"]
    m = re.search(r"min loss ([\d.e+-]+) at epoch", said)
    assert f"min loss {m.group(1)} at epoch" in out  # printed the same way
    cli("generate", "--model", tmp_path / "cli", "--backend", "sim", "--out", tmp_path / "gen", "--json", tmp_path / "gen.json")
    want = json.loads((tmp_path / "gen.json").read_text())["dtw"]["per_letter"]
    got = {m.group(1): m.group(2) for m in re.finditer(r"^│ ([a-z])\s+│ ([\d.]+)\s+│$", out, re.M)}
    assert got == {k: f"{v * 10:.3f}" for k, v in want.items()}, out  # the CLI's DTW table, x1e-1
    assert "DTW (x1e-1 m)" in out


def test_infer_from_recording_equals_the_cli(abc, tmp_path, monkeypatch):
    """The example recognises a recording exactly as `cernet infer --from` does (the same
    settings and calibration, the same progress and summary)."""
    import json

    from cernet_cli.data.dataset import load_dataset, save_dataset
    from cernet_cli.experiments.record import record
    from cernet_cli.robot.loop import session
    from cernet_cli.robot.registry import make_backend

    root, data = abc
    monkeypatch.setenv("CERNET_PROGRESS_EVERY", "0")
    model = tmp_path / "m"
    cli("train", "--data", data, "--preset", "A", "--epochs", 40, "--out", model)
    with session(make_backend("sim", {"variation": "human", "seed": 1})) as robot:
        ds = record(robot, "abc", person_draws=load_dataset(data)).dataset
    rec = save_dataset(ds, tmp_path / "rec.npz")
    out = run("infer_from_recording.py", "--model", str(model), "--recording", str(rec), env=_progress_env())
    cli("infer", "--model", model, "--from", rec, "--json", tmp_path / "i.json")
    want = json.loads((tmp_path / "i.json").read_text())
    rows = re.findall(r"^drawn ([a-z]): top-1 ([a-z]), top-2 ([a-z])$", out, re.M)
    assert [(r["label"], r["top1"], r["top2"]) for r in want["per_trial"]] == rows, out
    full = next(r for r in want["accuracy_vs_fraction"] if r["fraction"] == 1.0)  # the CLI's table, its 100 % row
    assert re.search(rf"^\W*100%\W+{full['top1']:.2f}\W+{full['top2']:.2f}\W", out, re.M), out
    assert "infer: " in out  # the CLI's progress lines


def test_infer_from_recording_quick_runs_on_its_own():
    out = run("infer_from_recording.py")
    rows = re.findall(r"^drawn ([a-z]): top-1 ([a-z]), top-2 ([a-z])$", out, re.M)
    assert [r[0] for r in rows] == ["l", "o"] and all(r[1] != r[2] for r in rows), out


def test_custom_backend():
    out = run("custom_backend.py")
    m = re.search(r"^a: followed with mean error ([\d.]+) mm", out, re.M)
    assert m and 0 < float(m.group(1)) < 20, out
    m = re.search(r"recorded a demonstration of 'a': \(100, 3\), ([\d.]+) mm from what the hand drew", out)
    assert m and float(m.group(1)) < 1.0, out
