"""`cernet record --backend reachy -o on_close=hold` stopped by SIGTERM during the second take
(issue 42, item 4): every joint of the arm is left stiff, read from the rehearsal server itself
(`cernet sim serve --as reachy`), both real processes."""

import signal
import socket
import subprocess
import sys
import time

import pytest

pytest.importorskip("reachy_sdk_api")
pytest.importorskip("grpc")
pytest.importorskip("placo")

pytestmark = pytest.mark.faults

CLI = [sys.executable, "-c", "from cernet_cli.cli import main; main()"]
ARM = ("shoulder_pitch", "shoulder_roll", "arm_yaw", "elbow_pitch", "forearm_yaw", "wrist_pitch", "wrist_roll", "gripper")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def joint_states(port: int, side: str = "l") -> dict[str, bool]:
    """Every joint of the arm -> compliant, as the server holds it (GetJointsState)."""
    import grpc
    from reachy_sdk_api import joint_pb2, joint_pb2_grpc

    names = [f"{side}_{n}" for n in ARM]
    with grpc.insecure_channel(f"127.0.0.1:{port}") as ch:
        stub = joint_pb2_grpc.JointServiceStub(ch)
        ids = [joint_pb2.JointId(name=n) for n in names]
        got = stub.GetJointsState(
            joint_pb2.JointsStateRequest(ids=ids, requested_fields=[joint_pb2.JointField.COMPLIANT]), timeout=10
        )
    return {n: s.compliant.value for n, s in zip(names, got.states)}


def wait_for(cond, timeout: float, proc=None) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc is not None and proc.poll() is not None:
            return False
        try:
            if cond():
                return True
        except Exception:  # the server not up yet
            pass
        time.sleep(0.02)
    return False


@pytest.fixture
def rehearsal():
    """A rehearsal server as its own process; its port."""
    port = _free_port()
    srv = subprocess.Popen(
        [*CLI, "sim", "serve", "--as", "reachy", "--port", str(port), "--delay", "0", "--variation", "none"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_for(lambda: joint_states(port) is not None, 180, srv), srv.communicate()
        yield port
    finally:
        srv.terminate()
        srv.communicate(timeout=60)


@pytest.mark.parametrize("after", [0.0, 0.4], ids=["take-start", "mid-take"])
def test_hold_leaves_every_joint_stiff_after_a_sigterm_mid_take(rehearsal, tmp_path, after):
    # before: shoulder_pitch stiff, the other joints compliant (the SDK's stream stopped before
    # it had sent every joint's register)
    port, out = rehearsal, tmp_path / "rec"
    rec = subprocess.Popen(
        [
            *CLI,
            "record",
            "--backend",
            "reachy",
            "-o",
            "host=127.0.0.1",
            "-o",
            f"port={port}",
            "-o",
            "on_close=hold",
            "-o",
            "home_duration=0.5",
            "--letters",
            "ab",
            "--steps",
            "60",
            "--countdown",
            "0",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_for((out / "demonstrations.npz").exists, 180, rec), rec.communicate()  # take 1 saved
        assert wait_for(lambda: all(joint_states(port).values()), 60, rec), rec.communicate()  # take 2: compliant
        time.sleep(after)
        rec.send_signal(signal.SIGTERM)
        _, err = rec.communicate(timeout=120)
    finally:
        if rec.poll() is None:
            rec.kill()
    assert rec.returncode == 143, err
    time.sleep(1.0)
    states = joint_states(port)
    assert not any(states.values()), states  # every joint stiff
