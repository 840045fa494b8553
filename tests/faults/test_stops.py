"""Every stop keeps the finished work (issue 13, items 1-2): Ctrl-C, SIGTERM and SIGHUP during
the 2nd letter of `generate`, and during `train`, on the simulator."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import EXIT, STEPS, SignalAt, invoke

from cernet_cli.data.dataset import load_dataset
from cernet_cli.model.memory import Stepper, load_model

pytestmark = pytest.mark.faults


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=["int", "term", "hup"])
def test_generate_stop_mid_letter_keeps_finished_letters(model_dir, tmp_path, monkeypatch, sig):
    # before: exit 2 "trajectories contain NaN", no generated.npz, no steps.npz, no --json
    SignalAt(monkeypatch, Stepper, "observe", STEPS + 10, sig)  # the 2nd letter, step 10
    r = invoke("generate", "--model", model_dir, "--letters", "abc", "--out", tmp_path / "G", "--json", tmp_path / "g.json")
    assert r.exit_code == EXIT[sig], r.output
    assert "NaN" not in r.stderr
    gen = load_dataset(tmp_path / "G" / "generated.npz")
    assert gen.labels == ["a"] and gen.steps == STEPS  # the finished letter
    z = np.load(tmp_path / "G" / "steps.npz")
    assert list(z["labels"]) == ["a", "b"] and list(z["finished"]) == [True, False]
    assert z["steps_done"][0] == STEPS and 0 < z["steps_done"][1] < STEPS  # the partial one, marked
    assert np.isfinite(z["observed"][1, : z["steps_done"][1]]).all()
    s = json.loads((tmp_path / "g.json").read_text())
    assert s["interrupted"] and s["finished"] == ["a"]
    if sig != signal.SIGINT:
        assert signal.Signals(sig).name in r.stderr  # the real cause


def test_generate_sigterm_on_physics_keeps_finished_letters(model_dir, tmp_path, monkeypatch):
    """The same stop on the physics backend leaves the same files as on sim."""
    _backend_class("mujoco")
    SignalAt(monkeypatch, Stepper, "observe", STEPS + 10, signal.SIGTERM)
    r = invoke(
        "generate",
        "--model",
        model_dir,
        "--backend",
        "mujoco",
        "--letters",
        "abc",
        "--out",
        tmp_path / "G",
        "--json",
        tmp_path / "g.json",
    )
    assert r.exit_code == 143, r.output
    gen = load_dataset(tmp_path / "G" / "generated.npz")
    assert gen.labels == ["a"] and gen.steps == STEPS
    z = np.load(tmp_path / "G" / "steps.npz")
    assert list(z["labels"]) == ["a", "b"] and list(z["finished"]) == [True, False]
    assert json.loads((tmp_path / "g.json").read_text())["interrupted"]


def test_train_sigterm_keeps_best_so_far(data_file, tmp_path, monkeypatch):
    # before: SIGTERM at 12 s left nothing on disk (only the periodic checkpoint every 500 epochs)
    import cernet_cli.training.rules.bptt as B

    SignalAt(monkeypatch, B, "bptt_epoch", 4, signal.SIGTERM)
    r = invoke(
        "train",
        "--data",
        data_file,
        "--preset",
        "A",
        "--epochs",
        1000,
        "--out",
        tmp_path / "R",
        "--threads",
        1,
        "--device",
        "cpu",
    )
    assert r.exit_code == 143, r.output
    mem = load_model(tmp_path / "R")
    assert 1 <= mem.meta["epochs_done"] <= 4 and np.isfinite(mem.meta["min_loss"])
    assert json.loads((tmp_path / "R" / "run.json").read_text())["interrupted"]


def _cpu_seconds(pid: int) -> float | None:
    """The process's user + system CPU time (Linux /proc), None where it cannot be read."""
    import os

    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _let_it_compute(pid: int, cpu_s: float, wall_limit_s: float = 90.0) -> None:
    """Wait until the process has run ``cpu_s`` more seconds of CPU (at most ``wall_limit_s`` of
    wall time): a fixed sleep gave it too little on a loaded machine (killed before its first
    epoch ended, nothing to keep: seen once with three jobs on the two cores)."""
    start, t0 = _cpu_seconds(pid), time.monotonic()
    if start is None:
        time.sleep(cpu_s)
        return
    while time.monotonic() - t0 < wall_limit_s:
        now = _cpu_seconds(pid)
        if now is None or now - start >= cpu_s:
            return
        time.sleep(0.2)


def test_train_sigterm_real_process(data_file, tmp_path):
    """The same, as a separate process killed from outside (what `kill PID` does)."""
    out = tmp_path / "R"
    p = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "from cernet_cli.cli import main; main()",
            "train",
            "--data",
            str(data_file),
            "--preset",
            "A",
            "--epochs",
            "100000",
            "--out",
            str(out),
            "--threads",
            "1",
            "--device",
            "cpu",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / ".cernet.lock").exists() and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.2)
        _let_it_compute(p.pid, 8.0)  # some epochs (~10/s here), far fewer than the first periodic save
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143, err
    mem = load_model(out)
    assert mem.meta["epochs_done"] >= 1 and np.isfinite(mem.meta["min_loss"])


def _backend_class(name):
    if name == "mujoco":
        pytest.importorskip("mujoco")
    from cernet_cli.robot.registry import get_backend_class

    return get_backend_class(name)


@pytest.mark.parametrize("backend", ["sim", "mujoco"])
def test_record_sigterm_keeps_finished_letters(tmp_path, monkeypatch, backend):
    SignalAt(monkeypatch, _backend_class(backend), "tick", 15, signal.SIGTERM)  # letter b (10 ticks per letter)
    r = invoke("record", "--backend", backend, "--letters", "abc", "--steps", 10, "--out", tmp_path / "rec")
    assert r.exit_code == 143, r.output
    assert load_dataset(tmp_path / "rec" / "demonstrations.npz").labels == ["a"]


def test_perturb_sigterm_keeps_finished_kinds(model_dir, tmp_path, monkeypatch):
    SignalAt(monkeypatch, Stepper, "observe", 4 * STEPS + 5, signal.SIGTERM)  # after push (2 runs x 2 modes)
    r = invoke(
        "perturb",
        "--model",
        model_dir,
        "--letters",
        "a",
        "--kind",
        "both",
        "--start",
        5,
        "--end",
        8,
        "--truth",
        "auto",
        "--json",
        tmp_path / "p.json",
    )
    assert r.exit_code == 143, r.output
    s = json.loads((tmp_path / "p.json").read_text())
    assert list(s["kinds"]) == ["push"] and s["interrupted"]
