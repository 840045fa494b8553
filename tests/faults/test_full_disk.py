"""A disk that fills up while a command runs (issue 27, item 5): one readable line, exit 2,
everything written before kept whole, no 0-byte or partial file left.  The disk is a 4 MB tmpfs
filled to the last byte at a chosen moment (``conftest.Disk``)."""

import json

import numpy as np
import pytest
from conftest import STEPS, SignalAt, error_line, invoke

from cernet_cli.data.dataset import load_dataset
from cernet_cli.model.memory import Stepper, load_model

pytestmark = pytest.mark.faults


def no_partial_files(disk):
    files = disk.files()
    assert not [f for f, n in files.items() if n == 0 or ".tmp" in f or f.startswith("tmp")], files
    return files


def test_generate_disk_full_mid_run_keeps_the_finished_letter(model_dir, disk, monkeypatch):
    # before: a 0-byte generated.png, no --json, only "[Errno 28] No space left on device"
    SignalAt(monkeypatch, Stepper, "observe", STEPS + 10, None, action=disk.fill)  # during letter b
    r = invoke("generate", "--model", model_dir, "--letters", "abc", "--out", disk.root / "G", "--json", disk.root / "g.json")
    line = error_line(r)
    assert "No space left on device" in line and "generated.npz" in line and "1 finished letter(s) (a)" in line
    assert load_dataset(disk.root / "G" / "generated.npz").labels == ["a"]
    assert "G/generated.png" not in no_partial_files(disk)


def test_generate_disk_full_at_the_figure_says_what_is_kept(model_dir, disk, monkeypatch):
    import cernet_cli.report.figures as F

    orig = F.plot_letters

    def full_then_plot(*a, **kw):
        disk.fill()
        return orig(*a, **kw)

    monkeypatch.setattr(F, "plot_letters", full_then_plot)
    r = invoke("generate", "--model", model_dir, "--letters", "ab", "--out", disk.root / "G", "--json", disk.root / "g.json")
    line = error_line(r)
    assert "generated.png" in line and "g.json" in line and "No space left" in line
    assert "2 finished letter(s) saved in" in line
    assert load_dataset(disk.root / "G" / "generated.npz").labels == ["a", "b"]
    files = no_partial_files(disk)
    assert "G/generated.png" not in files and "g.json" not in files


def test_train_disk_full_keeps_the_last_checkpoint(data_file, disk, monkeypatch):
    # before: SafetensorError traceback at the first checkpoint, exit 1
    import cernet_cli.training.rules.bptt as B

    SignalAt(monkeypatch, B, "bptt_epoch", 4, None, action=disk.fill)  # after the epoch-2 checkpoint
    r = invoke(
        "train", "--data", data_file, "--preset", "A", "--epochs", 10, "--save-every", 2, "--out", disk.root / "R", "--threads", 1
    )
    line = error_line(r)
    assert "No space left on device" in line and "SafetensorError" not in r.output and str(disk.root / "R") in line
    mem = load_model(disk.root / "R")  # the epoch-2 checkpoint, whole
    assert mem.meta["epochs_done"] == 2 and np.isfinite(mem.meta["min_loss"])
    assert json.loads((disk.root / "R" / "resume.json").read_text())["epoch"] == 2
    no_partial_files(disk)


def test_record_disk_full_says_what_the_file_keeps(disk, monkeypatch):
    # before: exit 2 "[Errno 28]", nothing said of the 14 letters the file still held
    from cernet_backends.sim import SimBackend

    SignalAt(monkeypatch, SimBackend, "tick", 25, None, action=disk.fill)  # letter c (10 ticks per letter)
    r = invoke("record", "--backend", "sim", "--letters", "abcd", "--steps", 10, "--countdown", 0, "--out", disk.root / "rec.npz")
    line = error_line(r)
    assert "No space left on device" in line and "keeps 2 demonstration(s) (ab)" in line
    assert load_dataset(disk.root / "rec.npz").labels == ["a", "b"]
    no_partial_files(disk)


def test_rerun_save_on_a_full_disk_is_one_line_and_keeps_the_letters(model_dir, disk, tmp_path, monkeypatch):
    # before: RuntimeError "File-writer thread shut down prematurely" traceback, the letters lost
    pytest.importorskip("rerun")
    SignalAt(monkeypatch, Stepper, "observe", STEPS + 10, None, action=disk.fill)
    r = invoke(
        "generate",
        "--model",
        model_dir,
        "--letters",
        "ab",
        "--out",
        tmp_path / "G",
        "--rerun",
        f"save:{disk.root / 'live.rrd'}",
        "--json",
        tmp_path / "g.json",
    )
    line = error_line(r)
    assert "--rerun save" in line and "the disk is full" in line and "Traceback" not in r.output
    assert load_dataset(tmp_path / "G" / "generated.npz").labels == ["a", "b"]
    assert json.loads((tmp_path / "g.json").read_text())["finished"] == ["a", "b"]
    assert "live.rrd" not in no_partial_files(disk)  # not left cut off
