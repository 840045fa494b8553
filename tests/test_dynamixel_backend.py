"""DynamixelBackend end to end over both transports, against the emulated servo chain:
connect, observe (FK of the read joints), command (IK -> goals -> servos move), compliance,
joint limits, safe close, and every fault giving an error that names the servo and the joint."""

import itertools
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cernet_backends.dynamixel import DynamixelBackend
from cernet_backends.dynamixel import protocol as P
from cernet_backends.dynamixel.config import load_config
from cernet_backends.dynamixel.emulator import CanServer, PtyServer, ServoChain
from cernet_backends.dynamixel.transport import ServoError
from cernet_cli.robot.backend import BackendError
from cernet_cli.robot.loop import ControlLoop, session
from cernet_cli.robot.registry import make_backend

pytest.importorskip("dynamixel_sdk")
pytest.importorskip("placo")

REACHY = load_config("reachy2021_left")
_n = itertools.count()


def servo_angles(cfg, q_deg):
    """joint angles (deg, by name) -> emulator start angles (rad, by servo ID)."""
    return {j.id: j.direction * math.radians(q_deg.get(j.name, 0.0)) + j.zero_offset for j in cfg.joints}


HOME_DEG = {j.name: math.degrees(j.home or 0.0) for j in REACHY.joints}


class Rig:
    """An emulated chain served over one transport, and the backend options to reach it."""

    def __init__(self, transport, cfg=REACHY, ids=None, q_deg=None):
        self.cfg = cfg
        self.chain = ServoChain(
            ids if ids is not None else cfg.ids, positions=servo_angles(cfg, HOME_DEG if q_deg is None else q_deg)
        )
        if transport == "serial":
            self.server = PtyServer(self.chain).start()
            self.opts = {"transport": "serial", "port": self.server.port}
        else:
            channel = f"test-dxl-backend-{next(_n)}"
            self.server = CanServer(self.chain, "virtual", channel).start()
            self.opts = {"transport": "can", "can_interface": "virtual", "can_channel": channel}
        self.opts["config"] = str(cfg.path)

    def backend(self, **kw):
        # generous reply timeouts: this test machine is shared and often heavily loaded
        # and a short gentle release, to keep the tests quick
        return DynamixelBackend(**{"timeout_ms": 200.0, "release_s": 0.05, **self.opts, **kw})

    def joint(self, name):
        """Present joint angle (rad) from the emulated servo."""
        j = next(j for j in self.cfg.joints if j.name == name)
        return (self.chain.angle(j.id) - j.zero_offset) * j.direction

    def stop(self):
        self.server.stop()


@pytest.fixture(params=["serial", "can"])
def rig(request):
    r = Rig(request.param)
    yield r
    r.stop()


def test_registered_entry_point_and_options():
    b = make_backend("dynamixel", {"config": "small_arm"})
    assert isinstance(b, DynamixelBackend)
    assert b.features.workspace == ((0.08, -0.25, -0.05), (0.40, 0.25, 0.35)) and b.features.max_step == 0.02
    with pytest.raises(BackendError, match="transport must be one of serial, can"):
        DynamixelBackend(transport="usb")
    with pytest.raises(BackendError, match="no option"):
        DynamixelBackend(bogus=1)


def test_observe_is_fk_of_the_read_joints(rig):
    q_deg = {
        "l_shoulder_pitch": -20.0,
        "l_shoulder_roll": 15.0,
        "l_arm_yaw": 10.0,
        "l_elbow_pitch": -70.0,
        "l_forearm_yaw": 5.0,
        "l_wrist_pitch": -10.0,
        "l_wrist_roll": 3.0,
    }
    for j in REACHY.joints:  # through zero offsets and directions
        rig.chain.move_by_hand(j.id, j.direction * math.radians(q_deg[j.name]) + j.zero_offset)
    with rig.backend() as b:
        x = b.observe()
        q = np.radians([q_deg[n] for n in b.kin.joint_names])
        np.testing.assert_allclose(x, b.kin.fk(q), atol=2e-3)  # 1 tick = 0.088 deg
        got = b.joint_positions()
        assert got["l_shoulder_roll"] == pytest.approx(math.radians(15.0), abs=2e-3)
        # connect changed no torque and left every goal at the present position
        assert not any(rig.chain.torque(i) for i in REACHY.ids)
        assert all(abs(rig.chain.servos[i].goal - rig.chain.servos[i].position) <= 1 for i in REACHY.ids)


def test_command_moves_the_servos_to_the_target(rig):
    with rig.backend() as b:
        loop = ControlLoop(b)
        x0 = loop.observe()
        target = x0 + np.array([0.04, -0.03, -0.05])
        for _ in range(25):
            loop.observe()
            loop.move(target)
        assert all(rig.chain.torque(i) for i in REACHY.ids)  # torque on to move
        time.sleep(0.2)
        x = b.observe()
        assert np.linalg.norm(x - target) < 0.005, (x, target)
        # the emulated joints really are where FK says
        q = np.array([rig.joint(n) for n in b.kin.joint_names])
        np.testing.assert_allclose(b.kin.fk(q), x, atol=2e-3)


def test_compliant_and_back(rig):
    with rig.backend() as b:
        b.command(b.observe())
        assert all(rig.chain.torque(i) for i in REACHY.ids)
        b.set_compliant(True)
        assert not any(rig.chain.torque(i) for i in REACHY.ids)
        x0 = b.observe()
        elbow = REACHY.joints[3]
        rig.chain.move_by_hand(elbow.id, elbow.zero_offset + elbow.direction * math.radians(-40))
        x1 = b.observe()
        assert np.linalg.norm(x1 - x0) > 0.05  # the hand moved it
        assert b.joint_positions()["l_elbow_pitch"] == pytest.approx(math.radians(-40), abs=2e-3)
        b.set_compliant(False)  # stiffen where the hand left it
        assert all(rig.chain.torque(i) for i in REACHY.ids)
        time.sleep(0.2)
        np.testing.assert_allclose(b.observe(), x1, atol=1e-3)  # no jump


def test_goals_never_beyond_the_joint_map_limits(rig):
    with rig.backend() as b:
        real_ik = b.kin.ik
        b.kin.ik = lambda q0, x, **kw: real_ik(q0, x, **kw) + 10.0  # an IK gone mad
        b.command(b.observe())
        b.observe()  # a round trip: the (unanswered) sync write has been applied
        for j in REACHY.joints:
            lo, hi = sorted((j.to_ticks(j.lower), j.to_ticks(j.upper)))
            assert lo <= rig.chain.servos[j.id].goal <= hi
        q = b.joint_positions()  # the joints the backend reports are the clamped goals' joints
        assert set(q) == {j.name for j in REACHY.joints}
        for j in REACHY.joints:
            assert min(j.lower, j.upper) - 1e-3 <= q[j.name] <= max(j.lower, j.upper) + 1e-3, j.name
        b.kin.ik = real_ik
        # an unreachable target: every goal stays within limits, joint steps stay bounded
        prev = None
        for _ in range(15):
            b.command(np.array([2.0, 2.0, 2.0]))
            b.observe()
            g = {j.name: j.from_ticks(rig.chain.servos[j.id].goal) for j in REACHY.joints}
            for j in REACHY.joints:
                assert j.lower - 1e-3 <= g[j.name] <= j.upper + 1e-3
            if prev is not None:
                assert max(abs(g[n] - prev[n]) for n in g) <= 0.1 + 2e-3
            prev = g


@pytest.mark.parametrize(
    "fault,kind,text",
    [
        ("silent", "timeout", "stopped answering"),
        ("crc", "crc", "corrupted reply"),
        ("hardware", "hardware", "hardware error: overload"),
    ],
)
def test_faults_name_the_servo_and_joint(rig, fault, kind, text):
    b = rig.backend(release_s=0.05)
    with b:
        b.command(b.observe())
        rig.chain.set_fault(23, fault)
        t0 = time.monotonic()
        with pytest.raises(ServoError, match=text) as e:
            for _ in range(3):
                b.observe()
        assert time.monotonic() - t0 < 1.0  # no hang
        assert "servo ID 23 (joint l_elbow_pitch)" in str(e.value) and e.value.kind == kind
        assert isinstance(e.value, BackendError)
    # close after the fault still released the others
    assert not any(rig.chain.torque(i) for i in REACHY.ids if i != 23)


def test_missing_servo_at_connect(rig):
    rig.stop()
    r = Rig("serial" if rig.opts["transport"] == "serial" else "can", ids=[20, 21, 22, 23, 24, 25])
    try:
        t0 = time.monotonic()
        with pytest.raises(ServoError, match=r"servo ID 26 \(joint l_wrist_roll\) does not answer"):
            r.backend().connect()
        assert time.monotonic() - t0 < 2.0
    finally:
        r.stop()


def test_connect_checks_hardware_error_and_operating_mode(rig):
    rig.chain.set_fault(22, "hardware")
    with pytest.raises(ServoError, match=r"servo ID 22 \(joint l_arm_yaw\) reports a hardware error: overload"):
        rig.backend().connect()
    rig.chain.set_fault(22, None)
    rig.chain.servos[21].table[P.ADDR_OPERATING_MODE] = 16  # PWM mode, torque off: fixed
    with rig.backend() as b:
        b.observe()
    assert rig.chain.servos[21].table[P.ADDR_OPERATING_MODE] == P.OPERATING_MODE_POSITION
    rig.chain.servos[21].table[P.ADDR_OPERATING_MODE] = 16
    rig.chain.servos[21].table[P.ADDR_TORQUE_ENABLE] = 1  # ... torque on: refused
    with pytest.raises(BackendError, match=r"servo ID 21 \(joint l_shoulder_roll\) is in operating mode 16"):
        rig.backend().connect()


def test_close_releases_gently_or_holds(rig):
    b = rig.backend(release_s=0.1)
    b.connect()
    b.command(b.observe())
    gains = [rig.chain.servos[i].table[P.ADDR_POSITION_P_GAIN] for i in REACHY.ids]
    b.close()
    b.close()  # twice is fine
    assert not any(rig.chain.torque(i) for i in REACHY.ids)
    assert [rig.chain.servos[i].table[P.ADDR_POSITION_P_GAIN] for i in REACHY.ids] == gains  # restored
    b = rig.backend(on_close="hold")
    b.connect()
    b.command(b.observe())
    b.close()
    assert all(rig.chain.torque(i) for i in REACHY.ids)


def test_ctrl_c_leaves_the_arm_released(rig):
    b = rig.backend(release_s=0.05)
    with pytest.raises(KeyboardInterrupt):
        with session(b):
            b.command(b.observe())
            assert all(rig.chain.torque(i) for i in REACHY.ids)
            raise KeyboardInterrupt
    assert not any(rig.chain.torque(i) for i in REACHY.ids)


def test_close_after_interrupted_transaction_and_with_a_dead_servo(rig):
    b = rig.backend(release_s=0.05)
    b.connect()
    b.command(b.observe())
    if rig.opts["transport"] == "serial":
        b.transport.port.is_using = True  # as if Ctrl-C hit inside an SDK call
    rig.chain.set_fault(25, "silent")
    t0 = time.monotonic()
    b.close()
    assert time.monotonic() - t0 < 1.5  # the dead servo costs one timeout, not one per write
    assert not any(rig.chain.torque(i) for i in REACHY.ids if i != 25)


def test_home_goes_to_the_joint_map_home(rig):
    for j in REACHY.joints:
        rig.chain.move_by_hand(j.id, j.zero_offset)  # all joints at 0
    with rig.backend(max_joint_step=0.3) as b:
        b.home()
        for j in REACHY.joints:
            assert rig.joint(j.name) == pytest.approx(j.home, abs=0.03)


def test_a_control_cycle_follows_the_targets(rig, capsys):
    """40 observe + command cycles (the timing is bench/backend_cycle.py's business)."""
    with rig.backend() as b:
        x = b.observe()
        ts, seen = [], []
        for k in range(40):
            t0 = time.perf_counter()
            seen.append(b.observe())
            b.command(x + np.array([0.0, 0.01 * math.sin(k / 5), 0.0]))
            ts.append(time.perf_counter() - t0)
    med = float(np.median(ts)) * 1e3
    with capsys.disabled():
        print(f"\n[{rig.opts['transport']}] read+IK+write cycle, 7 servos: median {med:.2f} ms, max {max(ts) * 1e3:.2f} ms")
    seen = np.array(seen)
    assert np.isfinite(seen).all() and np.abs(seen - x).max() < 0.03  # it follows the 1 cm wave, no jump


def test_small_arm_config_over_emulate_option():
    for transport in ("serial", "can"):
        with DynamixelBackend(config="small_arm", emulate=True, transport=transport, timeout_ms=200.0) as b:
            x0 = b.observe()
            target = x0 + np.array([0.03, 0.03, -0.02])
            for _ in range(20):
                b.observe()
                b.command(target)
                b.tick()
            time.sleep(0.1)
            assert np.linalg.norm(b.observe() - target) < 0.005


def _write(tmp_path, text):
    urdf = Path(load_config("small_arm").urdf)
    p = tmp_path / "arm.toml"
    p.write_text(f'[arm]\nurdf = "{urdf}"\ntip_frame = "tip"\n' + text)
    return p


@pytest.mark.parametrize(
    "joints,msg",
    [
        ("[joints.base_yaw]\nid = 1\nlimits_deg = [-10, 10]\nprotocol = 1.0\n", "Protocol 2.0 only"),
        ("[joints.a]\nid = 1\nlimits_deg = [-10, 10]\n[joints.b]\nid = 1\nlimits_deg = [-10, 10]\n", "share servo ID 1"),
        ("[joints.base_yaw]\nid = 1\nlimits_deg = [-10, 190]\n", "outside the servo's 0..4095"),
        ("[joints.base_yaw]\nid = 1\nlimits_deg = [10, -10]\n", "lower < upper"),
        ("[joints.base_yaw]\nid = 1\nlimits_deg = [-10, 10]\ndirection = 2\n", "direction must be 1 or -1"),
        ("", "needs \\[joints"),
    ],
)
def test_joint_map_errors(tmp_path, joints, msg):
    with pytest.raises(BackendError, match=msg):
        load_config(_write(tmp_path, joints))


def test_unknown_config_and_bad_port():
    with pytest.raises(BackendError, match="bundled one: reachy2021_left, small_arm"):
        DynamixelBackend(config="nope")
    b = DynamixelBackend(config="small_arm", port="/dev/does-not-exist-cernet")
    with pytest.raises(BackendError, match="cannot open serial port"):
        b.connect()
    b.close()


# --- the cernet CLI over both transports ----------------------------------------------------------
def _cli_opts(rig):
    o = rig.opts
    if o["transport"] == "serial":
        return ["-o", f"config={o['config']}", "-o", f"port={o['port']}"]
    return [
        "-o",
        f"config={o['config']}",
        "-o",
        "transport=can",
        "-o",
        "can_interface=virtual",
        "-o",
        f"can_channel={o['can_channel']}",
    ]


def test_cli_record_over_the_transport(rig, tmp_path):
    """`cernet record --backend dynamixel`: the compliant arm is moved by a (simulated) hand."""
    from typer.testing import CliRunner

    from cernet_cli.cli import app
    from cernet_cli.data.dataset import load_dataset

    stop = threading.Event()
    elbow = REACHY.joints[3]

    def hand():
        a = math.radians(-87.0)
        while not stop.is_set():
            if not rig.chain.torque(elbow.id):
                a += 0.01
                rig.chain.move_by_hand(elbow.id, elbow.direction * a + elbow.zero_offset)
            time.sleep(0.01)

    th = threading.Thread(target=hand, daemon=True)
    th.start()
    try:
        res = CliRunner().invoke(
            app,
            [
                "record",
                "--backend",
                "dynamixel",
                *_cli_opts(rig),
                "-o",
                "timeout_ms=200",
                "--letters",
                "a",
                "--steps",
                "12",
                "--countdown",
                "0",
                "--out",
                str(tmp_path / "rec"),
                "--json",
                str(tmp_path / "rec.json"),
            ],
        )
    finally:
        stop.set()
        th.join()
    assert res.exit_code == 0, res.output
    ds = load_dataset(tmp_path / "rec" / "demonstrations.npz")
    assert ds.trajectories.shape == (1, 12, 3) and ds.labels == ["a"]
    path = np.linalg.norm(np.diff(ds.trajectories[0], axis=0), axis=1).sum()
    assert path > 0.01  # the hand's motion was recorded
    assert not any(rig.chain.torque(i) for i in REACHY.ids)  # released at the end


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A tiny model (preset A, 5 epochs) of two 50-step letters: enough to drive the arm."""
    from typer.testing import CliRunner

    from cernet_cli.cli import app
    from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset

    tmp = tmp_path_factory.mktemp("dxl_model")
    src = load_dataset("builtin").select(["a", "b"]).first_per_class()
    t_old, t_new = np.linspace(0, 1, src.steps), np.linspace(0, 1, 50)
    short = np.stack([np.stack([np.interp(t_new, t_old, tr[:, d]) for d in range(3)], 1) for tr in src.trajectories])
    save_dataset(Dataset(short, src.labels, 0.05, {"source": "test"}), tmp / "ab50.npz")
    r = CliRunner().invoke(
        app,
        ["train", "--data", str(tmp / "ab50.npz"), "--preset", "A", "--seeds", "1", "--epochs", "5", "--out", str(tmp / "run")],
    )
    assert r.exit_code == 0, r.output
    return tmp / "run"


def test_cli_generate_over_the_transport(rig, model, tmp_path):
    """`cernet generate --backend dynamixel`: predictions -> IK -> servo goals; measured fed back."""
    import json

    from typer.testing import CliRunner

    from cernet_cli.cli import app

    res = CliRunner().invoke(
        app,
        [
            "generate",
            "--model",
            str(model),
            "--backend",
            "dynamixel",
            *_cli_opts(rig),
            "-o",
            "timeout_ms=200",
            "-o",
            "release_s=0.05",
            "--letters",
            "a",
            "--steps",
            "20",
            "--out",
            str(tmp_path / "gen"),
            "--json",
            str(tmp_path / "gen.json"),
        ],
    )
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "gen.json").read_text())
    assert s["backend"] == "dynamixel" and s["letters"] == ["a"] and not s["interrupted"]
    gen = np.load(tmp_path / "gen" / "steps.npz")
    obs, cmd = gen["observed"], gen["commands"]
    assert obs.shape == (1, 20, 3) and np.all(np.isfinite(obs))
    assert np.abs(obs - cmd).max() > 1e-5  # measured, not the command echoed
    # but following it: the tiny model asks for poses far from home (near the torso), so the
    # arm lags behind by a few cm at the joint step bound; it is much closer than home is
    home = DynamixelBackend(config="reachy2021_left").cfg
    q_home = np.array([j.home for j in home.joints])
    from cernet_backends.kinematics import ArmKinematics

    x_home = ArmKinematics(home.urdf, home.tip_frame).fk(q_home)
    lag = np.linalg.norm(obs[0, 1:] - cmd[0, :-1], axis=1).mean()
    assert lag < 0.3 * np.linalg.norm(cmd[0] - x_home, axis=1).mean(), lag
    assert not any(rig.chain.torque(i) for i in REACHY.ids)  # released at the end


def test_cli_generate_servo_lost(rig, model, tmp_path):
    from typer.testing import CliRunner

    from cernet_cli.cli import app

    threading.Timer(0.6, rig.chain.set_fault, args=(24, "silent")).start()
    t0 = time.monotonic()
    res = CliRunner().invoke(
        app,
        [
            "generate",
            "--model",
            str(model),
            "--backend",
            "dynamixel",
            *_cli_opts(rig),
            "-o",
            "timeout_ms=200",
            "-o",
            "release_s=0.05",
            "--letters",
            "ab",
            "--out",
            str(tmp_path / "gen"),
        ],
    )
    assert res.exit_code == 2, res.output
    assert "servo ID 24 (joint l_forearm_yaw) stopped answering" in " ".join(res.output.split())
    assert time.monotonic() - t0 < 15
    assert not any(rig.chain.torque(i) for i in REACHY.ids if i != 24)


@pytest.mark.slow
def test_cli_perturb_offset_over_the_transport(rig, model, tmp_path):
    import json

    from typer.testing import CliRunner

    from cernet_cli.cli import app

    res = CliRunner().invoke(
        app,
        [
            "perturb",
            "--model",
            str(model),
            "--backend",
            "dynamixel",
            *_cli_opts(rig),
            "-o",
            "timeout_ms=200",
            "-o",
            "release_s=0.05",
            "--letters",
            "a",
            "--kind",
            "offset",
            "--start",
            "20",
            "--end",
            "25",
            "--no-open-loop",
            "--out",
            str(tmp_path / "p"),
            "--json",
            str(tmp_path / "p.json"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "a" in json.dumps(json.loads((tmp_path / "p.json").read_text()))
    assert not any(rig.chain.torque(i) for i in REACHY.ids)


def test_cli_infer_live_over_the_transport(rig, model, tmp_path):
    """`cernet infer --backend dynamixel`: a (simulated) hand moves the compliant arm, the model
    recognises online from the measured tip."""
    import json

    from typer.testing import CliRunner

    from cernet_cli.cli import COMMANDS, app

    if "infer" not in [c[0] for c in COMMANDS]:
        pytest.skip("cernet infer is not there yet")
    stop = threading.Event()
    elbow, yaw = REACHY.joints[3], REACHY.joints[2]

    def hand():
        k = 0
        while not stop.is_set():
            if not rig.chain.torque(elbow.id):
                k += 1
                rig.chain.move_by_hand(elbow.id, elbow.zero_offset + elbow.direction * math.radians(-87 + 0.5 * k))
                rig.chain.move_by_hand(yaw.id, yaw.zero_offset + yaw.direction * math.radians(10 * math.sin(k / 10)))
            time.sleep(0.01)

    th = threading.Thread(target=hand, daemon=True)
    th.start()
    try:
        res = CliRunner().invoke(
            app,
            [
                "infer",
                "--model",
                str(model),
                "--backend",
                "dynamixel",
                *_cli_opts(rig),
                "-o",
                "timeout_ms=200",
                "-o",
                "release_s=0.05",
                "--iters",
                "2",
                "--out",
                str(tmp_path / "inf"),
                "--json",
                str(tmp_path / "inf.json"),
            ],
        )
    finally:
        stop.set()
        th.join()
    assert res.exit_code == 0, res.output
    s = json.loads((tmp_path / "inf.json").read_text())
    assert s["backend"] == "dynamixel" and s["steps"] == 50
    assert s["top1"] in ("a", "b") and np.isfinite(s["mse"])
    obs = np.load(tmp_path / "inf" / "live.npz")["observed"]
    assert obs.shape == (50, 3) and np.linalg.norm(np.diff(obs, axis=0), axis=1).sum() > 0.02  # the hand's motion
    assert not any(rig.chain.torque(i) for i in REACHY.ids)  # released at the end
