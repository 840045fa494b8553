"""`cernet record --backend reachy` when the rehearsal server dies mid-session (issue 42, item 20):
it says so in one line and exits promptly.  It took 20-40 s at a load of 10-15: the error path
imported torch (cli.common.user_errors imported model.checkpoint for CheckpointError, a
ValueError anyway), seconds of imports on a busy machine after the robot was already lost."""

import subprocess
import sys
import time

import pytest
from test_reachy_hold import CLI, wait_for

pytestmark = pytest.mark.faults

# where the process says, as it ends, whether torch was imported (a record loads none)
PRELUDE = (
    "import atexit, sys; _said = sys.argv.pop(); atexit.register(lambda: open(_said, 'w').write(str('torch' in sys.modules))); "
)


def test_record_exits_promptly_when_the_server_dies(tmp_path):
    from test_reachy_hold import _free_port, joint_states

    port = _free_port()
    srv = subprocess.Popen(
        [*CLI, "sim", "serve", "--as", "reachy", "--port", str(port), "--delay", "0"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    out, said = tmp_path / "rec", tmp_path / "torch.txt"
    try:
        assert wait_for(lambda: joint_states(port) is not None, 180, srv)
        code = PRELUDE + "from cernet_cli.cli import main; main()"
        rec = subprocess.Popen(
            [sys.executable, "-c", code, "record", "--backend", "reachy", "-o", "host=127.0.0.1", "-o", f"port={port}"]
            + ["--letters", "abc", "--countdown", "0", "--out", str(out), str(said)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert wait_for((out / "demonstrations.npz").exists, 180, rec), rec.communicate()
        time.sleep(0.5)  # letter b under way
        srv.kill()
        srv.wait(30)
        t0 = time.monotonic()
        try:
            _, err = rec.communicate(timeout=120)
        finally:
            if rec.poll() is None:
                rec.kill()
        took = time.monotonic() - t0
    finally:
        if srv.poll() is None:
            srv.kill()
    assert rec.returncode == 2, err
    errors = [l for l in err.splitlines() if l.startswith("error:")]
    assert len(errors) == 1 and "lost the connection to the Reachy" in errors[0], err
    assert "Traceback" not in err
    assert said.read_text() == "False"  # the error path loads no torch
    assert took < 15.0, took  # a generous behaviour bound (about 0.1 s on a quiet machine), not a benchmark
