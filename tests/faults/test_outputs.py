"""Outputs (issue 13, items 6-8): one writer per output, a run folder is one run, paths checked
before the work, and a failed final write keeps what it can and says where."""

import errno
import os

import numpy as np
import pytest
from conftest import invoke, one_line_error

from cernet_cli.data.dataset import load_dataset
from cernet_cli.files import output_lock
from cernet_cli.model.memory import load_model

pytestmark = pytest.mark.faults


def test_second_record_into_one_folder_is_refused(tmp_path):
    # before: two `cernet record` into one folder both reported success; only the last writer's letters survived
    out = tmp_path / "rec"
    with output_lock(out / ".demonstrations.npz.lock", "x"):  # what a running `cernet record` holds
        line = one_line_error(invoke("record", "--backend", "sim", "--letters", "a", "--steps", 10, "--out", out))
    assert "another cernet process" in line and str(os.getpid()) in line
    r = invoke("record", "--backend", "sim", "--letters", "a", "--steps", 10, "--out", out)  # free again
    assert r.exit_code == 0, r.output
    assert load_dataset(out / "demonstrations.npz").labels == ["a"]


def _train(data, out, *extra):
    return invoke(
        "train", "--data", data, "--preset", "A", "--epochs", 2, "--out", out, "--threads", 1, "--device", "cpu", *extra
    )


def test_second_train_into_one_folder_is_refused(data_file, tmp_path):
    out = tmp_path / "run"
    with output_lock(out / ".cernet.lock", "x"):
        line = one_line_error(_train(data_file, out))
    assert "another cernet process" in line


def test_run_folder_is_one_run(data_file, tmp_path):
    # before: re-training into a folder with more seeds left the old seed files, and load_model
    # picked an old run's seed
    out = tmp_path / "run"
    assert _train(data_file, out, "--seeds", 2, "--first-seed", 5).exit_code == 0
    line = one_line_error(_train(data_file, out))
    assert "already holds a run" in line and "--overwrite" in line
    r = _train(data_file, out, "--overwrite")
    assert r.exit_code == 0, r.output
    # the new run's files only: its checkpoint and the calibration cernet train stores beside it
    assert sorted(p.name for p in out.glob("seed_*")) == ["seed_00.json", "seed_00.recognition.json", "seed_00.safetensors"]
    assert load_model(out).meta["seed"] == 0


def test_overwrite_never_clears_a_folder_that_is_not_a_run(data_file, tmp_path):
    out = tmp_path / "home"
    out.mkdir()
    (out / "thesis.tex").write_text("keep me")
    line = one_line_error(_train(data_file, out, "--overwrite"))
    assert "not a cernet run" in line and (out / "thesis.tex").exists()


def test_output_paths_checked_before_the_work(model_dir, tmp_path, monkeypatch):
    # before: --out on an existing file, --json on a folder: a traceback after the run, results lost
    from cernet_backends.sim import SimBackend

    moved = []
    monkeypatch.setattr(SimBackend, "command", lambda self, t: moved.append(t))
    f = tmp_path / "file"
    f.write_text("x")
    line = one_line_error(invoke("generate", "--model", model_dir, "--letters", "a", "--out", f))
    assert "existing file" in line
    r = invoke("generate", "--model", model_dir, "--letters", "a", "--out", tmp_path / "G", "--json", tmp_path)
    assert r.exit_code == 2 and "is a folder" in r.output
    assert moved == []  # nothing ran


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_out_checked_up_front(model_dir, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        line = one_line_error(invoke("generate", "--model", model_dir, "--letters", "a", "--out", ro / "G"))
        assert "not writable" in line
    finally:
        ro.chmod(0o700)


def test_failed_final_write_keeps_what_it_can(model_dir, tmp_path, monkeypatch):
    # before: a full disk after the run: traceback, results lost
    import cernet_cli.data.dataset as D

    def full(*a, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(D, "save_dataset", full)
    r = invoke("generate", "--model", model_dir, "--letters", "a", "--out", tmp_path / "G")
    assert r.exit_code == 2 and "Traceback" not in r.output
    line = [l for l in r.stderr.splitlines() if l.startswith("error:")][0]
    assert "generated.npz (No space left" in line and "kept: every step saved in" in line and "steps.npz" in line
    assert np.isfinite(np.load(tmp_path / "G" / "steps.npz")["observed"]).all()  # kept, and said where


def test_full_disk_refused_before_the_run(model_dir, tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    from cernet_backends.sim import SimBackend

    moved = []
    monkeypatch.setattr(SimBackend, "command", lambda self, t: moved.append(t))
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**9, 10**9, 100))
    line = one_line_error(invoke("generate", "--model", model_dir, "--letters", "a", "--out", tmp_path / "G"))
    assert "MB free" in line and moved == []
