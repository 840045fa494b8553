"""What the backends tell a user: the doctor's install
hint, --letter-trials on mujoco, and the small things (help examples, unit labels, rounded option
defaults, a missing --rerun folder, .gitignore, plurals, a line per take, perturb's figure)."""

from __future__ import annotations

import importlib.util
import io
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from cernet_cli.cli import app

ROOT = Path(__file__).resolve().parents[1]
HAS_MUJOCO = importlib.util.find_spec("mujoco") is not None
STEPS = 20


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def text(renderable, width=200) -> str:
    buf = io.StringIO()
    Console(file=buf, width=width, color_system=None).print(renderable)
    return buf.getvalue()


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    """Preset A trained for a few epochs on two built-in letters, shortened."""
    from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    root = tmp_path_factory.mktemp("tiny")
    ds = load_dataset("builtin").select(list("ab"))
    idx = np.linspace(0, ds.steps - 1, STEPS).round().astype(int)
    save_dataset(Dataset(ds.trajectories[:, idx], ds.labels, ds.dt, {"source": "test"}), root / "ab.npz")
    train(TrainConfig(preset="A", seeds=1, epochs=5, threads=1), str(root / "ab.npz"), out=root / "run")
    return root / "run"


# --- item 5: one source for every install hint ---------------------------------------------------
def test_the_doctor_gives_the_reachy_install_that_backends_and_the_docs_give(monkeypatch):
    from cernet_backends.reachy import ReachyBackend
    from cernet_cli import doctor as D
    from cernet_cli.cli.backends import backend_info

    monkeypatch.setattr(ReachyBackend, "missing", classmethod(lambda cls: ["reachy_sdk"]))
    fix = {c.name: c for c in D.check_backends()}["backend reachy"].fix
    row = {r["name"]: r for r in backend_info()}["reachy"]
    # before: the doctor said pip install 'cernet[reachy]', an extra without reachy-sdk
    assert fix == ReachyBackend.install_command() and fix in row["install"]
    assert "scripts/install_reachy.sh" in fix
    assert "scripts/install_reachy.sh" in (ROOT / "docs" / "reachy.md").read_text()


def test_the_reachy_sdk_import_error_gives_the_same_install():
    from cernet_backends.reachy import ReachyBackend
    from cernet_backends.reachy.sdk import INSTALL

    assert ReachyBackend.install_command() in INSTALL and ReachyBackend.install_hint() == INSTALL


# --- item 6: --letter-trials on mujoco -----------------------------------------------------------
@pytest.mark.skipif(not HAS_MUJOCO, reason="mujoco is not installed (pip install 'cernet[mujoco]')")
def test_the_physics_arms_person_writes_each_letter_the_trials_asked():
    from cernet_backends.mujoco import MujocoBackend
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.data.truth import truth_array

    ref = truth_array(load_dataset("builtin"), list("aabb"), STEPS)
    obs = MujocoBackend().simulate_demonstrations(ref, "human", seed=0)
    assert obs.shape == (4, STEPS, 3)
    assert np.abs(obs[0] - obs[1]).max() > 1e-4  # two trials of a letter are two takes
    assert np.abs(obs[:2].mean(0) - ref[0]).max() < np.abs(obs[:2].mean(0) - ref[2]).max()  # of that letter


@pytest.mark.skipif(not HAS_MUJOCO, reason="mujoco is not installed (pip install 'cernet[mujoco]')")
def test_infer_letter_trials_on_mujoco_runs_every_letter_the_trials_asked(tiny_model, tmp_path):
    js = tmp_path / "infer.json"
    r = invoke(
        "infer", "--model", tiny_model, "--backend", "mujoco", "--letter-trials", 2, "--letters", "ab",
        "--iters", 2, "--every", 10, "--window", 20, "--json", js,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert json.loads(js.read_text())["trials"] == 4  # before: one live trial of 'a'


# --- item 10: the small things -------------------------------------------------------------------
def test_no_help_runs_two_examples_together(monkeypatch):
    for command in app.registered_commands:
        for line in (command.help or "").splitlines():
            # an example, then straight on a new sentence: "... --json gen.json[/] Each of your takes: ..."
            assert not re.search(r"\[bold\]cernet [^\]]*\[/\] +[A-Z]", line), (command.name, line)
    monkeypatch.setenv("COLUMNS", "80")
    out = " ".join(invoke("generate", "--help").output.split())
    assert "gen.json Each" not in out and "(each of your takes)" in out


def test_the_dtw_unit_is_said_plainly():
    from cernet_cli.cli.generate import dtw_table

    out = text(dtw_table({"per_letter": {"a": 0.0213}, "mean": 0.0213, "sd": 0.0}, open_loop=False))
    assert "DTW (x1e-1 m)" in out and "0.213" in out and "(m, x1e-1)" not in out


def test_backends_shows_option_defaults_rounded():
    from cernet_cli.cli.backends import backend_info, backends_table, options_table

    rows = backend_info()
    out = text(backends_table(rows)) + text(options_table(rows))
    assert "0000000" not in out  # before: table_z=-0.41000000000000003
    if HAS_MUJOCO:
        assert "table_z=-0.41" in out


def test_rerun_save_into_a_missing_folder_is_refused_and_not_created(tmp_path):
    missing = tmp_path / "nonexistent" / "dir"
    r = invoke("record", "--letters", "a", "--steps", 10, "--out", tmp_path / "rec", "--rerun", f"save:{missing / 'x.rrd'}")
    assert r.exit_code == 2, r.output
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and "does not exist" in lines[0] and "Traceback" not in r.output
    assert not (tmp_path / "nonexistent").exists()


def test_the_readmes_output_folders_are_ignored_but_the_code_is_not():
    def ignored(path):
        return subprocess.run(["git", "check-ignore", "--no-index", "-q", path], cwd=ROOT).returncode == 0

    for folder in ("data/new/demonstrations.npz", "reports/r.md", "report/report.md", "runs/C/run.json"):
        assert ignored(folder), folder
    for code in ("cernet_cli/data/format.py", "cernet_cli/report/markdown.py", "tests/test_readers.py"):
        assert not ignored(code), code


def test_record_says_each_take_and_counts_in_the_singular(tmp_path):
    r = invoke("record", "--letters", "ab", "--steps", 10, "--out", tmp_path / "rec")
    assert r.exit_code == 0, r.output
    out = " ".join(r.output.split())
    assert "take 1/1 of 'a' saved (1 trajectory in" in out  # before: only the final line
    assert "take 1/1 of 'b' saved (2 trajectories in" in out
    r = invoke("record", "--letters", "a", "--steps", 10, "--out", tmp_path / "one")
    assert "1 trajectory in" in " ".join(r.output.split()) and "1 trajectories" not in r.output


def test_the_backend_guide_says_its_record_needs_the_sdk():
    guide = (ROOT / "docs" / "write-a-backend.md").read_text()
    at = guide.index("cernet record   --backend myarm")
    before = guide[guide.rindex("```bash", 0, at) - 600 : at]
    assert "myarm_sdk" in before and "does not ship" in before
    assert "cernet_plotter.emulator" in guide  # a plugin that runs without hardware


@pytest.mark.parametrize("backend", ["sim"] + (["mujoco"] if HAS_MUJOCO else []))
def test_perturb_writes_its_figure(tiny_model, tmp_path, backend):
    out = tmp_path / "p"
    r = invoke(
        "perturb", "--model", tiny_model, "--backend", backend, "--letters", "a", "--kind", "push",
        "--start", 5, "--end", 8, "--out", out,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    png = out / "push_perturbation.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and "figure: " in r.output
