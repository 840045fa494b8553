"""Resuming a run from its last checkpoint (training/resume.py): `train(resume=True)`,
`cernet train --resume`, and `cernet sweep` going on with a run that a kill cut short.

A resumed run must equal the uninterrupted one exactly (same loss history, same weights), and a
kill must lose at most one checkpoint interval."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from typer.testing import CliRunner

from cernet_cli.cli import app
from cernet_cli.training import sweep as S
from cernet_cli.training.config import TrainConfig, from_options
from cernet_cli.training.loop import train
from cernet_cli.training.resume import META_FILE, STATE_FILE, ResumeError

runner = CliRunner()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.data.dataset import save_dataset

    return str(save_dataset(builtin_alphabet().select(["a", "b", "c"]), tmp_path_factory.mktemp("d") / "abc.npz"))


class Killed(Exception):
    """Stands for a kill: train() does not catch it, so only the periodic state is on disk."""


def stop_at(epoch: int, exc: BaseException):
    def progress(done, loss, best):
        if done == epoch:
            raise exc

    return progress


CASES = {  # rule -> train() keywords: bptt with a schedule (state in the epoch), release on a 3-layer net
    "bptt": dict(preset="A", rule="bptt", lr=1e-2, schedule="cosine", warmup=3, alpha_decay_at=0.5),
    "release": dict(preset="D", rule="release"),
}


def _same_run(a, b, ra, rb) -> None:
    assert np.array_equal(ra.history, rb.history)
    assert ra.min_loss == rb.min_loss and ra.best_epoch == rb.best_epoch
    for s in ra.seeds:
        x, y = (load_file(str(d / f"seed_{s:02d}.safetensors")) for d in (a, b))
        assert x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)
        ja, jb = (json.loads((d / f"seed_{s:02d}.json").read_text()) for d in (a, b))
        assert ja["loss_history"] == jb["loss_history"] and ja["best_epoch"] == jb["best_epoch"]


@pytest.mark.parametrize("rule", sorted(CASES))
def test_a_killed_run_resumes_from_its_last_checkpoint_and_equals_the_uninterrupted_one(tmp_path, data, rule):
    kw = dict(CASES[rule], seeds=2, epochs=12, save_every=4, threads=1)
    a, b = tmp_path / "straight", tmp_path / "killed"
    ra = train(from_options(**kw), data, out=a)
    with pytest.raises(Killed):
        train(from_options(**kw), data, out=b, progress=stop_at(7, Killed()))
    assert json.loads((b / META_FILE).read_text())["epoch"] == 4  # the last checkpoint before the kill
    rb = train(from_options(**kw), data, out=b, resume=True)
    assert rb.resumed_from == 4 and rb.epochs_done == 12 and not rb.interrupted
    _same_run(a, b, ra, rb)
    assert not (b / META_FILE).exists() and not (b / STATE_FILE).exists()  # finished: no state left
    assert json.loads((b / "run.json").read_text())["resumed_from"] == 4


def test_ctrl_c_keeps_the_state_of_the_epoch_it_stopped_at(tmp_path, data):
    kw = dict(CASES["bptt"], seeds=1, epochs=10, save_every=4, threads=1)
    a, b = tmp_path / "straight", tmp_path / "stopped"
    ra = train(from_options(**kw), data, out=a)
    rs = train(from_options(**kw), data, out=b, progress=stop_at(6, KeyboardInterrupt()))
    assert rs.interrupted and rs.epochs_done == 6
    assert json.loads((b / META_FILE).read_text())["epoch"] == 6  # nothing lost
    rb = train(from_options(**kw), data, out=b, resume=True)
    assert rb.resumed_from == 6
    _same_run(a, b, ra, rb)


def test_resume_refuses_other_settings_a_missing_state_and_a_torn_write(tmp_path, data):
    kw = dict(CASES["bptt"], seeds=1, epochs=10, save_every=4, threads=1)
    with pytest.raises(Killed):
        train(from_options(**kw), data, out=tmp_path, progress=stop_at(5, Killed()))
    with pytest.raises(ResumeError, match="lr"):
        train(from_options(**{**kw, "lr": 3e-3}), data, out=tmp_path, resume=True)
    with pytest.raises(ResumeError, match="seeds"):
        train(from_options(**{**kw, "seeds": 2}), data, out=tmp_path, resume=True)
    doc = json.loads((tmp_path / META_FILE).read_text())
    (tmp_path / META_FILE).write_text(json.dumps({**doc, "epoch": 8}))  # the JSON of a later save, older tensors
    with pytest.raises(ResumeError, match="disagree"):
        train(from_options(**kw), data, out=tmp_path, resume=True)
    with pytest.raises(ResumeError, match="nothing to resume"):
        train(from_options(**kw), data, out=tmp_path / "empty", resume=True)


def test_cli_train_resume(tmp_path, data):
    out = tmp_path / "run"
    args = ["train", "--data", data, "--preset", "A", "--epochs", "9", "--save-every", "3", "--out", str(out), "--threads", "1"]
    with pytest.raises(Killed):
        train(TrainConfig(preset="A", epochs=9, save_every=3, threads=1), data, out=out, progress=stop_at(5, Killed()))
    r = runner.invoke(app, args)
    assert r.exit_code != 0 and "--resume" in " ".join(r.output.split())  # refused, and says how to go on
    r = runner.invoke(app, args + ["--resume"])
    assert r.exit_code == 0, r.output
    assert "resumed at epoch 3" in r.output
    assert json.loads((out / "run.json").read_text())["epochs"] == 9
    r = runner.invoke(app, args + ["--resume"])  # finished: nothing to resume
    assert r.exit_code != 0 and "no unfinished run" in " ".join(r.output.split())


def test_sweep_goes_on_with_an_unfinished_run_from_its_checkpoint(tmp_path, data):
    specs = S.expand_grid({"preset": "A", "seeds": 2, "epochs": 10, "rule": ["bptt", "release"]})
    straight = S.run_sweep(specs, tmp_path / "straight", data, engine="local", save_every=4)
    assert straight.counts()["done"] == 2
    cut = tmp_path / "cut"
    spec = next(s for s in specs if s.rule == "bptt")
    with pytest.raises(Killed):  # the bptt run killed at epoch 7: its state says 4
        train(replace(spec.config, save_every=4, threads=1), data, out=cut / spec.name, progress=stop_at(7, Killed()))
    res = S.run_sweep(specs, cut, data, engine="local", save_every=4)
    assert res.runs[spec.name]["status"] == "done" and res.runs[spec.name]["resumed_from"] == 4
    for name in (s.name for s in specs):
        a, b = (json.loads((d / name / "seed_01.json").read_text()) for d in (tmp_path / "straight", cut))
        assert a["loss_history"] == b["loss_history"]


def test_a_sweep_killed_by_sigkill_loses_at_most_one_checkpoint_interval(tmp_path, data):
    """The goal of issue 15, end to end: a real process killed with SIGKILL mid-run, then the same sweep again.
    Killed once its state says epoch 50: 150 epochs still to go (200 in all; the resumed run and the
    straight one for comparison are most of the test's time)."""
    every, epochs = 25, 200
    out = tmp_path / "sweep"
    cmd = [
        sys.executable,
        "-c",
        "from cernet_cli.cli import main; main()",
        "sweep",
        "--engine",
        "local",
        "-p",
        "A",
        "--seeds",
        "1",
        "--epochs",
        str(epochs),
        "--data",
        data,
        "--save-every",
        str(every),
        "--out",
        str(out),
    ]
    state = out / "A_bptt" / META_FILE
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if json.loads(state.read_text())["epoch"] >= 2 * every:
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.005)
        assert proc.poll() is None, "the sweep finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    saved = json.loads(state.read_text())["epoch"]
    assert saved >= 2 * every and saved % every == 0 and saved < epochs
    specs = S.expand_grid({"preset": "A", "seeds": 1, "epochs": epochs})
    res = S.run_sweep(specs, out, data, engine="local", save_every=every)
    assert res.runs["A_bptt"]["resumed_from"] == saved  # lost: only the epochs after the last state
    ref = train(TrainConfig(preset="A", seeds=1, epochs=epochs, threads=1), data, out=tmp_path / "straight")
    got = json.loads((out / "A_bptt" / "seed_00.json").read_text())
    assert got["loss_history"] == json.loads((tmp_path / "straight" / "seed_00.json").read_text())["loss_history"]
    assert ref.epochs_done == epochs
