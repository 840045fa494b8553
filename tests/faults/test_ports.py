"""Ports (issue 27, items 6 and 19): `--rerun serve` listens on loopback unless a host is named
(checked on the socket the kernel holds, not the printed URL); a port in use is refused in one
line before anything moves, by `--rerun serve:PORT` and by `cernet sim serve` (no second
listener through SO_REUSEPORT)."""

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import error_line, invoke

from cernet_cli.model.memory import Stepper

pytestmark = pytest.mark.faults


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> set[str]:
    """The local addresses the kernel has a LISTEN socket on ``port`` for (/proc/net/tcp, tcp6)."""
    found = set()
    for name in ("tcp", "tcp6"):
        path = Path("/proc/net") / name
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            cols = line.split()
            addr, hexport = cols[1].split(":")
            if cols[3] != "0A" or int(hexport, 16) != port:
                continue
            raw = bytes.fromhex(addr)
            if len(raw) == 4:
                found.add(socket.inet_ntop(socket.AF_INET, raw[::-1]))
            else:  # four little-endian 32-bit words
                words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
                found.add(socket.inet_ntop(socket.AF_INET6, words))
    return found


@pytest.fixture
def linux():
    if not Path("/proc/net/tcp").exists():
        pytest.skip("reads the kernel's socket table (/proc/net/tcp)")


@pytest.mark.parametrize(
    "spec, bound", [("serve:{port}", {"127.0.0.1"}), ("serve:0.0.0.0:{port}", {"0.0.0.0"})], ids=["loopback", "every-interface"]
)
def test_rerun_serve_binds_loopback_unless_told(linux, spec, bound):
    # before: --rerun serve bound 0.0.0.0 (ss) while printing rerun+http://127.0.0.1:PORT
    pytest.importorskip("rerun")
    from cernet_cli.viz.logger import VizConfig, open_viz

    port = _free_port()
    v = open_viz(spec.format(port=port), config=VizConfig(classes=list("ab")))
    try:
        deadline = time.monotonic() + 30
        while not listening(port) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert listening(port) == bound
    finally:
        v.close()


@pytest.mark.parametrize("other", ["127.0.0.1", "0.0.0.0"])
def test_rerun_serve_on_a_port_in_use_is_refused_before_the_arm_moves(model_dir, tmp_path, monkeypatch, other):
    # before: "serving on ...", the letters drawn, then a traceback at the end and the letters lost
    pytest.importorskip("rerun")
    steps = []
    monkeypatch.setattr(Stepper, "observe", lambda *a, **k: steps.append(1))
    with socket.socket() as busy:
        busy.bind((other, 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = invoke("generate", "--model", model_dir, "--letters", "ab", "--out", tmp_path / "G", "--rerun", f"serve:{port}")
    line = error_line(r)
    assert f"cannot listen on 127.0.0.1:{port}" in line and "another server" in line
    assert not steps and not (tmp_path / "G").exists()


def test_sim_serve_on_a_port_in_use_fails_with_one_line(tmp_path):
    # before: both listened (SO_REUSEPORT) and the second exited 0
    pytest.importorskip("reachy_sdk_api")
    port = _free_port()
    cmd = [sys.executable, "-c", "from cernet_cli.cli import main; main()", "sim", "serve", "--as", "reachy", "--port", str(port)]
    first = subprocess.Popen(cmd + ["--duration", "300"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while first.poll() is None and time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.2)
        assert first.poll() is None, first.communicate()
        second = subprocess.run(cmd + ["--duration", "5"], capture_output=True, text=True, timeout=180)
    finally:
        first.terminate()
        first.communicate(timeout=60)
    assert second.returncode == 2, (second.stdout, second.stderr)
    lines = [l for l in second.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and f"cannot listen on 127.0.0.1:{port}" in lines[0], second.stderr
    assert "Traceback" not in second.stderr
