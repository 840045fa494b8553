"""`cernet sweep` writes only run folders it owns (issue 27, items 1-2): a user's file in
``OUT/<run>`` survives, with or without --overwrite; a cernet run the sweep did not write is
replaced only with --overwrite; a folder a running `cernet train` holds (``.cernet.lock``) is
refused, said so, and sweep.json does not claim it done."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import error_line, invoke, one_line_error

pytestmark = pytest.mark.faults


def _sweep(data_file, out, *extra):
    return invoke(
        "sweep", "-p", "A", "--seeds", "1", "--epochs", "3", "--data", data_file, "--out", out, "--engine", "local", *extra
    )


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "overwrite"])
def test_sweep_never_deletes_a_users_file(data_file, tmp_path, overwrite):
    # before: shutil.rmtree(sw/A_bptt) deleted thesis.tex, without --overwrite
    run = tmp_path / "sw" / "A_bptt"
    run.mkdir(parents=True)
    (run / "thesis.tex").write_text("\\documentclass{article}")
    r = _sweep(data_file, tmp_path / "sw", *(["--overwrite"] if overwrite else []))
    line = error_line(r)
    assert "thesis.tex" in line and "not a cernet run" in line
    assert (run / "thesis.tex").read_text() == "\\documentclass{article}"
    assert not (run / "run.json").exists()


def test_sweep_replaces_a_foreign_cernet_run_only_with_overwrite(data_file, tmp_path):
    out = tmp_path / "sw"
    r = invoke("train", "--data", data_file, "--preset", "A", "--epochs", 2, "--out", out / "A_bptt", "--threads", 1)
    assert r.exit_code == 0, r.output
    before = sorted(p.name for p in (out / "A_bptt").iterdir())
    line = error_line(_sweep(data_file, out))
    assert "did not write" in line and "--overwrite" in line
    assert sorted(p.name for p in (out / "A_bptt").iterdir()) == before  # untouched
    r = _sweep(data_file, out, "--overwrite")
    assert r.exit_code == 0, r.output
    assert json.loads((out / "A_bptt" / "run.json").read_text())["epochs"] == 3


def test_sweep_refuses_a_folder_a_running_train_holds(data_file, tmp_path):
    # before: the sweep deleted and wrote into the folder `cernet train` was writing; sweep.json said "done"
    out = tmp_path / "sw"
    run = out / "A_bptt"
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
            str(run),
            "--threads",
            "1",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:
            lock = run / ".cernet.lock"
            if lock.exists() and lock.read_text().strip() == str(p.pid):
                break
            time.sleep(0.2)
        assert p.poll() is None, p.communicate()
        before = {f.name: f.stat().st_mtime_ns for f in run.iterdir() if f.name != "run.json"}
        for folder_owner in ("listed", "unlisted"):
            if folder_owner == "listed":  # even a folder an earlier sweep wrote is not touched while held
                (out / "sweep.json").write_text(json.dumps({"runs": {"A_bptt": {"status": "failed"}}}))
            r = _sweep(data_file, out, "--overwrite")
            assert r.exit_code == 1, r.output
            assert "another cernet process" in r.output and f"pid {p.pid}" in r.output
            status = json.loads((out / "sweep.json").read_text())
            assert status["runs"]["A_bptt"]["status"] == "failed" and status["counts"]["done"] == 0
            assert p.poll() is None  # the train goes on, its folder intact
            assert (run / ".cernet.lock").read_text().strip() == str(p.pid)
            assert {f.name: f.stat().st_mtime_ns for f in run.iterdir() if f.name in before} == before
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143


def test_train_into_a_folder_the_sweep_holds_is_refused(data_file, tmp_path, monkeypatch):
    """The other way round: the sweep's run holds its folder while it trains."""
    import cernet_cli.training.rules.bptt as B

    out = tmp_path / "sw"
    seen = []
    orig = B.bptt_epoch

    def epoch(*a, **kw):
        if not seen:
            seen.append(None)  # once: the train below runs epochs too
            seen[0] = invoke(
                "train",
                "--data",
                data_file,
                "--preset",
                "A",
                "--epochs",
                2,
                "--out",
                out / "A_bptt",
                "--overwrite",
                "--threads",
                1,
            )
        return orig(*a, **kw)

    monkeypatch.setattr(B, "bptt_epoch", epoch)
    r = _sweep(data_file, out)
    assert r.exit_code == 0, r.output
    line = one_line_error(seen[0])
    assert "another cernet process" in line and f"pid {os.getpid()}" in line


def test_an_unfinished_run_it_did_not_write_is_resumed_never_cleared(data_file, tmp_path):
    """A `cernet train` killed in OUT/A_bptt: the sweep goes on from its state when the settings
    match; with other settings it refuses that run (said, files untouched) unless --overwrite."""
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    class Killed(Exception):
        pass

    def stop(done, loss, best):
        if done == 3:
            raise Killed

    run = tmp_path / "sw" / "A_bptt"
    with pytest.raises(Killed):
        train(TrainConfig(preset="A", seeds=1, epochs=3 + 2, save_every=2, threads=1), str(data_file), out=run, progress=stop)
    before = {f.name: f.stat().st_mtime_ns for f in run.iterdir()}
    r = _sweep(data_file, tmp_path / "sw")  # epochs 3, not 5: other settings
    assert r.exit_code == 1, r.output
    status = json.loads((tmp_path / "sw" / "sweep.json").read_text())["runs"]["A_bptt"]
    assert status["status"] == "failed" and "did not write" in status["error"] and "--overwrite" in status["error"]
    assert {f.name: f.stat().st_mtime_ns for f in run.iterdir() if f.name in before} == before
    r = _sweep(data_file, tmp_path / "sw")  # the same again: still not the sweep's to clear
    assert r.exit_code == 1 and {f.name: f.stat().st_mtime_ns for f in run.iterdir() if f.name in before} == before
    r = _sweep(data_file, tmp_path / "sw", "--overwrite")
    assert r.exit_code == 0, r.output
    assert json.loads((run / "run.json").read_text())["epochs"] == 3
