"""`-o urdf=` on sim and mujoco (issue 42, item 10): the arm description goes through
cernet_cli/readers.py (read_urdf: a regular file, a size cap, a link-count cap) before PlaCo or
MuJoCo sees it.  Before: a FIFO hung, /dev/zero read until MemoryError, a 20,000-link URDF ran
for more than 500 s."""

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.faults

CLI = [sys.executable, "-c", "from cernet_cli.cli import main; main()"]


def _backend(name):
    pytest.importorskip("placo")
    if name == "mujoco":
        pytest.importorskip("mujoco")
    return name


def many_links(path, n=20_000):
    """A URDF of ``n`` links in a chain (about 1.5 MB of text): cheap to write, slow for PlaCo."""
    parts = ['<?xml version="1.0"?>\n<robot name="long">\n']
    for i in range(n):
        parts.append(f'<link name="l{i}"/>\n')
        if i:
            parts.append(f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/></joint>\n')
    parts.append("</robot>\n")
    path.write_text("".join(parts))
    return path


def _record(backend, urdf, out):
    return subprocess.run(
        [*CLI, "record", "--backend", backend, "-o", f"urdf={urdf}", "--letters", "a", "--steps", "10", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=180,  # before: a FIFO or a 20,000-link URDF ran past this
    )


def _one_line(r):
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and "MemoryError" not in r.stderr, r.stderr[-2000:]
    errors = [l for l in r.stderr.splitlines() if l.startswith("error:")]
    assert len(errors) == 1, r.stderr
    return errors[0]


@pytest.mark.parametrize("backend", ["sim", "mujoco"])
def test_a_fifo_as_urdf_is_refused(tmp_path, backend):
    fifo = tmp_path / "arm.urdf"
    os.mkfifo(fifo)
    line = _one_line(_record(_backend(backend), fifo, tmp_path / "rec"))
    assert str(fifo) in line and "not a regular file" in line


@pytest.mark.parametrize("backend", ["sim", "mujoco"])
def test_a_device_as_urdf_is_refused(tmp_path, backend):
    line = _one_line(_record(_backend(backend), "/dev/zero", tmp_path / "rec"))
    assert "/dev/zero" in line and "not a regular file" in line


@pytest.mark.parametrize("backend", ["sim", "mujoco"])
def test_a_urdf_of_20000_links_is_refused_before_parsing(tmp_path, backend):
    urdf = many_links(tmp_path / "long.urdf")
    assert urdf.stat().st_size > 1_000_000
    line = _one_line(_record(_backend(backend), urdf, tmp_path / "rec"))
    assert "20,000 links" in line and "1,000" in line


def test_a_huge_urdf_file_is_refused_by_its_size(tmp_path):
    from cernet_cli.readers import MAX_URDF_BYTES, ReadError, read_urdf

    big = tmp_path / "big.urdf"
    with open(big, "wb") as fh:
        fh.truncate(MAX_URDF_BYTES + 1)  # sparse: no disk used
    with pytest.raises(ReadError, match="MB, more than a URDF may be"):
        read_urdf(big)


def test_the_built_in_arm_still_reads(tmp_path):
    """The project's own arm description passes the checks (and a copy of it given as -o urdf=)."""
    from cernet_backends.reachy2021 import URDF
    from cernet_cli.readers import read_urdf

    assert "<robot" in read_urdf(URDF)
    copy = tmp_path / "arm.urdf"
    copy.write_text(open(URDF).read())
    r = _record(_backend("sim"), copy, tmp_path / "rec")
    assert r.returncode == 0, r.stderr[-2000:]
