"""Environment variables cernet reads (issue 42, item 13): a value it will not use is one line
that names the variable and its range, where it is used; never a traceback at import or a
MemoryError."""

import os
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.faults, pytest.mark.timeout(300)]


def _cernet(*args, cwd, **env):
    full = {k: v for k, v in os.environ.items() if k not in ("CERNET_THREADS", "CERNET_MAX_READ_MB")}
    full.update({"OMP_NUM_THREADS": "1", **env})
    return subprocess.run(
        [sys.executable, "-c", "from cernet_cli.cli import main; main()", *map(str, args)],
        capture_output=True,
        text=True,
        env=full,
        cwd=cwd,
        timeout=240,
    )


def _one_line(r, name):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "MemoryError" not in r.stderr
    # OpenMP's own complaint when torch loads it (OMP_NUM_THREADS=abc) is libgomp's line, not cernet's
    lines = [l for l in r.stderr.splitlines() if l.strip() and not l.startswith("libgomp:")]
    assert len(lines) == 1, r.stderr
    assert name in lines[0] and ".." in lines[0], lines[0]  # the variable and its range
    return lines[0]


@pytest.mark.parametrize("value", ["abc", "0", "nan", "1e30"])
def test_cernet_max_read_mb(data_file, tmp_path, value):
    # before: `CERNET_MAX_READ_MB=1e3` (or abc) ended every command in a ValueError traceback at import
    line = _one_line(_cernet("data", "info", data_file, cwd=tmp_path, CERNET_MAX_READ_MB=value), "CERNET_MAX_READ_MB")
    assert value in line


def test_cernet_max_read_mb_in_range_is_used(data_file, tmp_path):
    r = _cernet("data", "info", data_file, cwd=tmp_path, CERNET_MAX_READ_MB="1e3")  # a number: 1000 MB
    assert r.returncode == 0, r.stderr
    r = _cernet("data", "info", data_file, cwd=tmp_path, CERNET_MAX_READ_MB="1")  # 1 MB: the file is smaller
    assert r.returncode == 0, r.stderr


def test_the_help_never_reads_them(tmp_path):
    r = _cernet("--help", cwd=tmp_path, CERNET_MAX_READ_MB="abc", CERNET_THREADS="abc")
    assert r.returncode == 0 and "Traceback" not in r.stderr


@pytest.mark.parametrize(
    "name, value",
    [("CERNET_THREADS", "100000"), ("CERNET_THREADS", "abc"), ("CERNET_THREADS", "0"), ("OMP_NUM_THREADS", "100000")],
)
def test_thread_counts(model_dir, tmp_path, name, value):
    # before: CERNET_THREADS=100000 -> MemoryError; abc or 0 silently ignored
    r = _cernet("generate", "--model", model_dir, "--letters", "a", "--out", tmp_path / "G", cwd=tmp_path, **{name: value})
    assert value in _one_line(r, name)
    assert not (tmp_path / "G" / "generated.npz").exists()


def test_choose_threads_refuses_out_of_range(monkeypatch):
    from cernet_cli.compute import MAX_THREADS, choose_threads
    from cernet_cli.readers import EnvError

    monkeypatch.setenv("CERNET_THREADS", "100000")
    with pytest.raises(EnvError, match=rf"CERNET_THREADS=100000: must be a whole number in 1\.\.{MAX_THREADS}"):
        choose_threads()
    monkeypatch.setenv("CERNET_THREADS", "3")
    assert choose_threads() == (3, "CERNET_THREADS")
    monkeypatch.setenv("CERNET_THREADS", "")
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert choose_threads() == (2, "OMP_NUM_THREADS")
    with pytest.raises(ValueError, match="threads must be in"):
        choose_threads(requested=100000)
