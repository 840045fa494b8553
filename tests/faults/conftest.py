"""Shared pieces of the fault-injection suite (issue 13): a tiny trained model, its data, and
helpers that run a command and check it stopped with one clear line."""

import os
import signal

import numpy as np
import pytest
from typer.testing import CliRunner

from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset

STEPS = 30  # short letters: the suite stays quick


@pytest.fixture(scope="session")
def data_file(tmp_path_factory):
    """Three built-in letters, shortened, as a dataset file (the model's training data)."""
    ds = load_dataset("builtin").select(list("abc"))
    idx = np.linspace(0, ds.steps - 1, STEPS).round().astype(int)
    path = tmp_path_factory.mktemp("data") / "abc.npz"
    save_dataset(Dataset(ds.trajectories[:, idx], ds.labels, ds.dt, {"source": "cernet record --backend sim"}), path)
    return path


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory, data_file):
    """Preset A trained for a few epochs on ``data_file``: a real checkpoint, quickly."""
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    out = tmp_path_factory.mktemp("model") / "run"
    train(TrainConfig(preset="A", seeds=1, epochs=5, threads=1), str(data_file), out=out)
    return out


def invoke(*args):
    from cernet_cli.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


def one_line_error(r, code=2):
    """Exit ``code``, no traceback, and exactly one line on stderr."""
    assert r.exit_code == code, (r.exit_code, r.output, r.exception)
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), repr(r.exception)
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.output
    return lines[0]


def error_line(r, code=2):
    """Exit ``code``, no traceback, exactly one ``error:`` line (a command's progress lines aside)."""
    assert r.exit_code == code, (r.exit_code, r.output, r.exception)
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output
    errors = " ".join(r.stderr.split()).split("error: ")[1:]
    assert len(errors) == 1, r.stderr
    return errors[0]


class SignalAt:
    """Send ``sig`` to this very process on the ``n``-th call of ``owner.name`` (a real signal,
    delivered while the command runs in this process's main thread)."""

    def __init__(self, monkeypatch, owner, name, n, sig, action=None):
        self.calls, self.n, self.sig, self.action = 0, n, sig, action
        orig = getattr(owner, name)

        def wrapped(*a, **kw):
            self.calls += 1
            if self.calls == self.n:
                if self.action is not None:
                    self.action()
                else:
                    os.kill(os.getpid(), self.sig)
            return orig(*a, **kw)

        monkeypatch.setattr(owner, name, wrapped)


EXIT = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129}


class Disk:
    """A small tmpfs of its own (root on Linux): ``fill()`` takes every free byte, as a disk that
    fills up while a command runs; unmounted at the end."""

    def __init__(self, root):
        self.root = root

    def fill(self) -> None:
        block = b"\0" * (1 << 16)
        with open(self.root / ".filler", "ab", buffering=0) as fh:
            for size in (1 << 16, 4096, 1):
                try:
                    while True:
                        fh.write(block[:size])
                except OSError:
                    continue

    def files(self):
        """Every file under the disk (the filler aside), with its size."""
        return {
            str(p.relative_to(self.root)): p.stat().st_size for p in self.root.rglob("*") if p.is_file() and p.name != ".filler"
        }


@pytest.fixture
def disk(tmp_path):
    import shutil
    import subprocess

    root = tmp_path / "disk"
    root.mkdir()
    if os.geteuid() != 0 or not shutil.which("mount"):
        pytest.skip("a full disk is simulated with a tmpfs, which needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(root)], capture_output=True, text=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()})")
    try:
        yield Disk(root)
    finally:
        subprocess.run(["umount", "-l", str(root)], capture_output=True)
