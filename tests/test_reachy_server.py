"""The simulated Reachy gRPC server, driven through the unmodified reachy-sdk 0.7.0 client."""

from __future__ import annotations

import importlib.util
import time

import numpy as np
import pytest

pytest.importorskip("reachy_sdk_api")
pytest.importorskip("grpc")
pytest.importorskip("placo")
if importlib.util.find_spec("reachy_sdk") is None:
    pytest.skip("reachy-sdk is not installed (scripts/install_reachy.sh)", allow_module_level=True)
from cernet_backends.reachy import _stop_sdk, _watch  # noqa: E402
from cernet_backends.reachy.sdk import import_reachy_sdk  # noqa: E402
from cernet_backends.reachy.server import GRIPPER, HOME_POSE, Person, ReachySimServer  # noqa: E402
from cernet_backends.reachy2021 import JOINTS  # noqa: E402

rs = import_reachy_sdk()


def wait_until(cond, timeout=3.0, every=0.02):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(every)
    return cond()


@pytest.fixture(scope="module")
def server():
    srv = ReachySimServer(port=0)
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def reachy(server):
    r = rs.ReachySDK("127.0.0.1", sdk_port=server.port)
    yield r
    _stop_sdk(r)


def chain(r):
    return list(r.l_arm.kinematics_chain.values())


def test_the_sdk_sees_the_left_arm(server, reachy):
    assert list(reachy.joints.keys()) == JOINTS + [GRIPPER]
    assert [j.name for j in chain(reachy)] == JOINTS
    assert hasattr(reachy, "l_arm") and not hasattr(reachy, "r_arm")
    assert len(reachy.fans.keys()) == 1 and len(reachy.force_sensors.keys()) == 0
    # the construction calls and the four long-lived streams reachy-sdk 0.7.0 makes (backends/reachy/server.py)
    assert wait_until(
        lambda: (
            server.counts.get("StreamJointsState", 0) >= 2
            and server.counts.get("StreamSensorStates", 0) >= 1
            and server.counts.get("StreamJointsCommands", 0) >= 1
        )
    )
    for rpc in ("GetAllJointsId", "GetJointsState", "GetAllFansId", "GetAllForceSensorsId"):
        assert server.counts.get(rpc, 0) >= 1, rpc
    # the initial state: the sim arm's home pose, in degrees, stiff
    q = np.deg2rad([j.present_position for j in chain(reachy)])
    np.testing.assert_allclose(q, server.arm.q, atol=1e-3)
    assert not any(j.compliant for j in chain(reachy))


def test_fk_matches_the_project_kinematics(server, reachy):
    np.testing.assert_allclose(reachy.l_arm.forward_kinematics([0] * 7)[:3, 3], [0, 0.202, -0.6475], atol=1e-6)
    np.testing.assert_allclose(reachy.l_arm.forward_kinematics([0, 0, 0, -90, 0, 0, 0])[:3, 3], [0.3675, 0.202, -0.28], atol=1e-6)
    rng = np.random.default_rng(0)
    kin = server.kin
    for _ in range(5):
        q = rng.uniform(np.rad2deg(kin.lower), np.rad2deg(kin.upper))
        T = reachy.l_arm.forward_kinematics(q.tolist())
        np.testing.assert_allclose(T, kin.fk_pose(np.deg2rad(q)), atol=1e-9)
    # with no argument: the present position
    T = reachy.l_arm.forward_kinematics()
    np.testing.assert_allclose(T[:3, 3], server.arm.kin.fk(server.arm.q), atol=1e-3)


def test_ik_round_trip(server, reachy):
    rng = np.random.default_rng(1)
    kin = server.kin
    for _ in range(4):
        q = np.rad2deg(kin.clip(np.deg2rad([0, 10, 0, -80, 0, 0, 0]) + rng.normal(0, 0.3, 7)))
        T = reachy.l_arm.forward_kinematics(q.tolist())
        q0 = (q + rng.normal(0, 5, 7)).tolist()
        sol = reachy.l_arm.inverse_kinematics(T, q0=q0)
        assert len(sol) == 7
        np.testing.assert_allclose(kin.fk(np.deg2rad(sol)), T[:3, 3], atol=2e-3)
        assert np.all(np.deg2rad(sol) >= kin.lower - 1e-6) and np.all(np.deg2rad(sol) <= kin.upper + 1e-6)
    # the authors' home pose is reachable from the server's default seed (elbow 90°)
    sol = reachy.l_arm.inverse_kinematics(HOME_POSE)
    np.testing.assert_allclose(kin.fk(np.deg2rad(sol)), HOME_POSE[:3, 3], atol=2e-3)


def test_ik_refuses_an_unreachable_target(reachy):
    T = HOME_POSE.copy()
    T[:3, 3] = [1.5, 0.2, 0.0]  # 1.5 m away: the arm is ~0.65 m long
    with pytest.raises(ValueError, match="No solution"):
        reachy.l_arm.inverse_kinematics(T)


def test_goal_positions_move_the_simulated_joints(server, reachy):
    reachy.turn_on("l_arm")
    target = np.array([10.0, 15.0, -5.0, -70.0, 5.0, 10.0, -5.0])
    for j, a in zip(chain(reachy), target):
        j.goal_position = float(a)
    assert wait_until(lambda: np.allclose(np.rad2deg(server.arm.q), target, atol=0.02))
    assert wait_until(lambda: np.allclose([j.present_position for j in chain(reachy)], target, atol=0.02))
    # it moved gradually (servo lag / velocity limit), and the server kept the goals
    assert np.allclose([server.by_name[n].goal_position for n in JOINTS], np.deg2rad(target), atol=1e-4)
    np.testing.assert_allclose(reachy.l_arm.forward_kinematics()[:3, 3], server.kin.fk(np.deg2rad(target)), atol=2e-3)


def test_compliance_toggles(server, reachy):
    reachy.turn_off("l_arm")
    assert wait_until(lambda: server.arm.compliant and all(server.by_name[n].compliant for n in JOINTS))
    assert wait_until(lambda: all(j.compliant for j in chain(reachy)))
    q_before = server.arm.q.copy()
    for j in chain(reachy):  # goals are ignored while compliant
        j.goal_position = 0.0
    time.sleep(0.3)
    np.testing.assert_allclose(server.arm.q, q_before, atol=1e-6)
    reachy.turn_on("l_arm")
    assert wait_until(lambda: not server.arm.compliant and not any(j.compliant for j in chain(reachy)))
    time.sleep(0.2)  # stiffening holds where the arm is: no jump
    np.testing.assert_allclose(server.arm.q, q_before, atol=1e-3)


def test_a_simulated_person_moves_the_compliant_arm(server, reachy):
    start = server.kin.fk(server.arm.q)
    path = start + np.linspace(0, 1, 20)[:, None] * np.array([-0.05, -0.05, -0.03])
    server.set_person(Person(path[None], variation="none", delay=0.2))
    try:
        reachy.turn_off("l_arm")
        assert wait_until(lambda: np.linalg.norm(reachy.l_arm.forward_kinematics()[:3, 3] - path[-1]) < 3e-3, timeout=4)
        reachy.turn_on("l_arm")
        time.sleep(0.2)
        np.testing.assert_allclose(reachy.l_arm.forward_kinematics()[:3, 3], path[-1], atol=3e-3)
    finally:
        server.set_person(None)


def test_stopping_the_server_kills_the_sdk_thread():
    """The SDK trap the backend guards against (docs/reachy.md): a dead stream ends its sync thread."""
    srv = ReachySimServer(port=0)
    srv.start()
    r = rs.ReachySDK("127.0.0.1", sdk_port=srv.port)
    _watch(r._sync_thread)  # its death is expected here: no traceback
    try:
        assert r._sync_thread.is_alive()
        srv.stop()
        assert wait_until(lambda: not r._sync_thread.is_alive(), timeout=3)
    finally:
        _stop_sdk(r)


def test_a_closed_client_ends_its_streams():
    srv = ReachySimServer(port=0, max_workers=8)
    srv.start()
    try:
        for _ in range(3):  # 3 clients x 4 streams > 8 workers: only works if streams end
            r = rs.ReachySDK("127.0.0.1", sdk_port=srv.port)
            assert r.l_arm.forward_kinematics().shape == (4, 4)
            _stop_sdk(r)
            assert not r._sync_thread.is_alive()
    finally:
        srv.stop()


def test_the_right_arm_is_the_left_one_mirrored():
    srv = ReachySimServer(port=0, right_arm=True)
    srv.start()
    r = rs.ReachySDK("127.0.0.1", sdk_port=srv.port)
    try:
        assert hasattr(r, "l_arm") and hasattr(r, "r_arm")
        assert [j.name for j in r.r_arm.kinematics_chain.values()][0] == "r_shoulder_pitch"
        M = np.diag([1.0, -1.0, 1.0, 1.0])
        sign = np.array([1, -1, -1, 1, -1, 1, -1])
        q = np.array([10.0, 20.0, -15.0, -80.0, 10.0, 5.0, -10.0])
        np.testing.assert_allclose(
            r.r_arm.forward_kinematics((sign * q).tolist()), M @ r.l_arm.forward_kinematics(q.tolist()) @ M, atol=1e-9
        )
        np.testing.assert_allclose(r.r_arm.forward_kinematics([0] * 7)[:3, 3], [0, -0.202, -0.6475], atol=1e-6)
        # its limits are mirrored too: r_shoulder_roll goes -180..10 degrees
        T = M @ HOME_POSE @ M
        sol = r.r_arm.inverse_kinematics(T)
        np.testing.assert_allclose(r.r_arm.forward_kinematics(sol)[:3, 3], T[:3, 3], atol=2e-3)
        assert -180 <= sol[1] <= 10
        # goals move the right arm only
        r.turn_on("r_arm")
        left_before = [j.present_position for j in chain(r)]
        for j, a in zip(r.r_arm.kinematics_chain.values(), sol):
            j.goal_position = a
        assert wait_until(lambda: np.allclose([j.present_position for j in r.r_arm.kinematics_chain.values()], sol, atol=0.05))
        np.testing.assert_allclose([j.present_position for j in chain(r)], left_before, atol=0.01)
    finally:
        _stop_sdk(r)
        srv.stop()


def test_cernet_sim_serve_as_reachy(tmp_path):
    """The command a user runs: serve, drive it with the SDK, Ctrl-C, a summary."""
    import re
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "from cernet_cli.cli import main; main()",
            "sim",
            "serve",
            "--as",
            "reachy",
            "--port",
            "0",
            "--person",
            "none",
            "--json",
            str(tmp_path / "s.json"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        line = ""
        for line in proc.stdout:
            if "127.0.0.1:" in line:
                break
        port = int(re.search(r"127\.0\.0\.1:(\d+)", line).group(1))
        r = rs.ReachySDK("127.0.0.1", sdk_port=port)
        np.testing.assert_allclose(r.l_arm.forward_kinematics([0] * 7)[:3, 3], [0, 0.202, -0.6475], atol=1e-6)
        _stop_sdk(r)
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=20)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out  # stopped by Ctrl-C: 128 + SIGINT, its summary written (issue 42, item 19)
    import json

    s = json.loads((tmp_path / "s.json").read_text())
    assert s["port"] == port and s["calls"]["ComputeArmFK"] == 1 and s["calls"]["GetAllJointsId"] == 1
