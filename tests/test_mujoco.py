"""The `mujoco` backend: the Reachy 2021 left arm as a body (issue 24).

The backend contract that `sim` passes (parametrised over both), then what only physics has:
gravity held by the servos by what their datasheet stiffness implies, a falling arm with the
torque off, a push that displaces and recovers, the hand-guided compliant arm, determinism,
one-line errors for bad options and URDFs MuJoCo cannot compile.
"""

import numpy as np
import pytest
from typer.testing import CliRunner

from cernet_cli.robot.backend import BackendError
from cernet_cli.robot.registry import get_backend_class, make_backend

mujoco = pytest.importorskip("mujoco")

from cernet_backends.mujoco import MujocoBackend, MujocoConfig  # noqa: E402
from cernet_backends.mujoco.arm import PhysicsArm  # noqa: E402
from cernet_backends.mujoco.servos import MX64, MX106, REACHY2021_LEFT  # noqa: E402
from cernet_backends.sim_world import HOME_TIP, URDF  # noqa: E402


@pytest.fixture(scope="module")
def arm():
    """One physics arm for the tests that reset it (building one takes a second or two)."""
    return PhysicsArm()


def _reset(a, **kw):
    a.set_compliant(False)
    a.teleport(a.home_q)
    return a


# --- the backend contract (what sim passes) ------------------------------------------------
@pytest.mark.parametrize("name", ["sim", "mujoco"])
def test_contract_registered_home_command_compliant_close(name):
    cls = get_backend_class(name)
    assert cls.name == name and cls.features.can_move and cls.features.can_push and cls.features.simulated
    with make_backend(name) as b:
        b.home()
        x0 = b.observe()
        # sim: exactly at the home tip; mujoco: the arm sags under gravity (bounded, see below)
        assert np.linalg.norm(x0 - HOME_TIP) < (1e-6 if name == "sim" else 0.06)
        assert set(b.joint_positions()) == set(b.arm.joint_names)
        target = x0 + np.array([0.0, 0.0, -0.02])
        b.command(target)
        b.tick()
        x1 = b.observe()
        assert 0.001 < np.linalg.norm(x1 - x0) < 0.018  # on the way, not teleported
        b.set_compliant(True)
        with pytest.raises(BackendError, match="compliant"):
            b.command(target)
        b.set_compliant(False)
        assert b.arm_description().urdf.is_file()
    b.close()  # twice is fine


@pytest.mark.parametrize("name", ["sim", "mujoco"])
def test_contract_bad_options_and_not_connected(name):
    cls = get_backend_class(name)
    with pytest.raises(BackendError, match="no option"):
        cls(nope=1)
    with pytest.raises(ValueError, match="variation"):
        cls(variation="wild")
    with pytest.raises(BackendError, match="noise"):
        cls(noise=-1)
    with pytest.raises(BackendError, match="not connected"):
        cls().observe()


@pytest.mark.parametrize("name", ["sim", "mujoco"])
def test_contract_push_moves_the_measured_tip(name):
    with make_backend(name) as b:
        b.home()
        for _ in range(5):
            b.tick()
        x0 = b.observe()
        b.push([0.03, 0, 0])
        b.tick()
        assert b.observe()[0] - x0[0] > 0.005


@pytest.mark.parametrize("name", ["sim", "mujoco"])
def test_contract_demonstrations_are_measured_and_seeded(name):
    t = np.linspace(0, 2 * np.pi, 40)
    ref = np.stack([0.3 + 0.04 * np.cos(t), 0.17 + 0.04 * np.sin(t), np.full(40, -0.38)], axis=1)
    b = make_backend(name)
    obs = b.simulate_demonstrations(ref, "none", seed=0)
    assert obs.shape == ref.shape
    assert np.abs(obs - ref).max() < 0.01  # the hand brings the tip along
    np.testing.assert_allclose(b.simulate_demonstrations(ref, "human", seed=1), b.simulate_demonstrations(ref, "human", seed=1))


# --- the servos: datasheet numbers -> stiffness ---------------------------------------------
def test_servo_numbers_are_the_datasheets():
    assert REACHY2021_LEFT["l_shoulder_pitch"] is MX106 and REACHY2021_LEFT["l_elbow_pitch"] is MX64
    assert [REACHY2021_LEFT[j].model for j in ("l_forearm_yaw", "l_wrist_pitch", "l_wrist_roll")] == ["AX-18A", "MX-28", "AX-18A"]
    # MX-106: 8.4 N m stall, P gain 32 -> Kp 4 per tick of 4096/rev on the 0-1023 scale
    np.testing.assert_allclose(MX106.stiffness, 8.4 * 4 * 4096 / (2 * np.pi) / 1023, rtol=1e-12)
    np.testing.assert_allclose(MX106.damping, 8.4 / (45 * 2 * np.pi / 60), rtol=1e-12)
    np.testing.assert_allclose(np.degrees(MX106.dead_band) * 2, 20 / 60, rtol=1e-12)  # 20 arcmin backlash


# --- gravity --------------------------------------------------------------------------------
def _gravity_torque(a) -> np.ndarray:
    g = np.zeros(a.model.nv)
    qv = a.data.qvel.copy()
    a.data.qvel[:] = 0.0
    mujoco.mj_rne(a.model, a.data, 0, g)
    a.data.qvel[:] = qv
    return g[a.ids["dof"]]


def test_servos_hold_the_arm_with_the_sag_their_stiffness_implies(arm):
    a = _reset(arm)  # teleport settles 0.5 s with the goals at home
    for _ in range(20):
        a.step(0.05)
    q, goal = a.q, a.home_q
    tau = _gravity_torque(a)  # what the servos must hold, at the sagged pose
    k = a.servos.stiffness
    expected = goal - tau / k  # static: k (goal - q) = gravity torque
    # each joint is within its dead band plus what its friction can hold of the exact static sag
    slack = a.servos.band + np.array([s.frictionloss for s in a.servos.servos]) / k + 1e-3
    big = np.abs(tau) > 0.3  # the loaded joints (shoulder pitch, elbow...)
    assert big.sum() >= 2
    assert np.all(np.abs(q - expected)[big] <= slack[big]), (q - expected, slack)
    assert np.all(np.abs(goal - q)[big] > 0.02)  # a real sag, not a rigid arm
    sag = np.linalg.norm(a.true_tip_position() - a.kin.fk(goal))
    assert 0.01 < sag < 0.06  # the stated sag: 1-6 cm at the home pose
    x = a.true_tip_position()
    for _ in range(40):  # and it holds there (2 s)
        a.step(0.05)
    assert np.linalg.norm(a.true_tip_position() - x) < 0.003


def test_torque_off_the_arm_falls():
    a = PhysicsArm(MujocoConfig(table_z=-1.0))  # no table under it
    x0 = a.true_tip_position()
    a.set_compliant(True)
    for _ in range(10):
        a.step(0.05)
    assert x0[2] - a.true_tip_position()[2] > 0.05  # 0.5 s without torque: it drops


def test_table_stops_the_pen():
    a = PhysicsArm(MujocoConfig(table_z=-0.38))
    a.set_compliant(True)
    for _ in range(20):
        a.step(0.05)
    assert a.true_tip_position()[2] > -0.38 - 0.001  # resting on the table, the pen's radius above
    assert a.contact_force() > 0.5


# --- pushes ---------------------------------------------------------------------------------
def test_push_of_3cm_displaces_at_least_1cm_and_outlasts_the_push_then_recovers(arm):
    a = _reset(arm)
    x0 = a.true_tip_position()
    dev = []
    for t in range(30):
        if 5 <= t <= 10:
            a.apply_push([0.03, 0, 0])
        a.step(0.05)
        dev.append(np.linalg.norm(a.true_tip_position() - x0))
    dev = np.array(dev)
    assert dev[5:11].max() >= 0.01
    assert np.all(dev[11:13] > 0.002)  # still displaced 2 control steps after
    assert dev[-1] < 0.004  # the servos bring it back
    assert np.linalg.norm(a.last_force) == 0


def test_push_force_is_the_static_equivalent(arm):
    a = _reset(arm)
    F = a.push_force([0.01, 0, 0])
    J = a._tip_jacobian()
    np.testing.assert_allclose(J @ ((J.T @ F) / a.servos.stiffness), [0.01, 0, 0], atol=1e-6)


def test_external_forces_report_the_push():
    with MujocoBackend() as b:
        b.home()
        assert b.external_forces() == []
        b.push([0.02, 0, 0])
        b.tick()
        ((p, F),) = b.external_forces()
        assert F[0] > 1.0 and np.allclose(p, b.arm.true_tip_position())


# --- compliance: the hand guides the tip -----------------------------------------------------
def test_hand_guides_the_compliant_arm_and_stiffening_holds(arm):
    a = _reset(arm)
    a.set_compliant(True)
    h = a.true_tip_position() + [0.03, -0.02, 0.02]
    for _ in range(20):
        a.move_hand(h)
        a.step(0.05)
    assert np.linalg.norm(a.true_tip_position() - h) < 0.005
    a.release_hand()
    a.set_compliant(False)
    x = a.true_tip_position()
    for _ in range(20):
        a.step(0.05)
    y = a.true_tip_position()
    assert np.linalg.norm(y - x) < 0.06  # held where it was, less the servos' sag (the hand let go)
    for _ in range(10):
        a.step(0.05)
    assert np.linalg.norm(a.true_tip_position() - y) < 0.003  # and it stays


# --- determinism, latency, noise ------------------------------------------------------------
def _run(**opts):
    with MujocoBackend(**opts) as b:
        b.home()
        x0, out = b.arm.true_tip_position(), []
        for t in range(15):
            b.command(x0 + [0.004 * (t + 1), 0, 0])
            b.tick()
            out.append(b.observe())
    return np.array(out)


def test_determinism_with_a_seed_and_latency():
    a, b = _run(noise=0.001, seed=3), _run(noise=0.001, seed=3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, _run(noise=0.001, seed=4))
    clean, late = _run(), _run(latency=3)
    assert not np.allclose(clean, late)
    moved = lambda x: np.linalg.norm(x[2] - x[0])  # noqa: E731
    assert moved(late) < 0.001 < moved(clean)  # 3 ticks late: nothing moved yet


# --- errors ---------------------------------------------------------------------------------
def _one_line(r):
    assert r.exit_code == 2, (r.exit_code, r.output)
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and "Traceback" not in r.output, r.stderr
    return lines[0]


def test_bad_options_give_one_line():
    for opt, what in (
        ("latency=-1", "latency"),
        ("latency=1.5", "whole"),
        ("timestep=1", "timestep"),
        ("gravity=maybe", "gravity"),
    ):
        with pytest.raises(BackendError, match=what):
            from cernet_cli.robot.registry import parse_options

            MujocoBackend(**parse_options([opt]))


def test_urdf_mujoco_cannot_compile_is_one_line(tmp_path):
    bad = tmp_path / "massless.urdf"
    text = (
        URDF.read_text()
        .replace('<link name="l_forearm"/>', '<link name="l_forearm_x"/>')
        .replace('<child link="l_forearm"/>', '<child link="l_forearm_x"/>')
        .replace('<parent link="l_forearm"/>', '<parent link="l_forearm_x"/>')
    )
    bad.write_text(text)  # a moving link with no mass and no inertial of ours
    with pytest.raises(BackendError) as e:
        PhysicsArm(MujocoConfig(urdf=str(bad)))
    assert "\n" not in str(e.value) and "MuJoCo cannot compile" in str(e.value) and "l_forearm_x" in str(e.value)
    junk = tmp_path / "junk.urdf"
    junk.write_text("<robot><link")
    with pytest.raises(BackendError, match="cannot read"):
        PhysicsArm(MujocoConfig(urdf=str(junk)))


def test_cli_bad_option_and_bad_urdf_one_line(tmp_path, data_model):
    line = _one_line(_gen(data_model, "-o", "latency=-1"))
    assert "latency" in line
    junk = tmp_path / "junk.urdf"
    junk.write_text("<robot><link")
    line = _one_line(_gen(data_model, "-o", f"urdf={junk}"))
    assert "junk.urdf" in line


def _gen(model, *args):
    from cernet_cli.cli import app

    return CliRunner().invoke(app, ["generate", "--model", str(model), "--backend", "mujoco", "--letters", "a", *map(str, args)])


@pytest.fixture(scope="module")
def data_model(tmp_path_factory):
    from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    ds = load_dataset("builtin").select(list("ab"))
    idx = np.linspace(0, ds.steps - 1, 30).round().astype(int)
    d = tmp_path_factory.mktemp("mjdata") / "ab.npz"
    save_dataset(Dataset(ds.trajectories[:, idx], ds.labels, ds.dt, {"source": "test"}), d)
    out = tmp_path_factory.mktemp("mjmodel") / "run"
    train(TrainConfig(preset="A", seeds=1, epochs=3, threads=1), str(d), out=out)
    return out


def test_user_urdf_works(tmp_path):
    own = tmp_path / "my_arm.urdf"
    own.write_text(URDF.read_text())
    with MujocoBackend(urdf=str(own)) as b:
        b.home()
        assert b.arm_description().urdf == own
        assert np.linalg.norm(b.observe() - HOME_TIP) < 0.06


def test_generate_closed_and_open_loop_differ_on_physics(data_model, tmp_path):
    from cernet_cli.experiments.generate import generate
    from cernet_cli.model.memory import load_model

    mem = load_model(data_model)
    with MujocoBackend() as b:
        closed = generate(mem, b, ["a"])
        opened = generate(mem, b, ["a"], closed_loop=False)
    assert np.isfinite(closed.observed).all() and np.isfinite(opened.observed).all()
    assert np.abs(closed.observed - opened.observed).max() > 1e-3


# --- `cernet sim serve --as reachy --physics mujoco` ----------------------------------------
def test_reachy_server_on_physics_the_sdk_sees_the_arm_sag_and_fall():
    import importlib.util

    if importlib.util.find_spec("reachy_sdk") is None or importlib.util.find_spec("reachy_sdk_api") is None:
        pytest.skip("reachy-sdk is not installed (scripts/install_reachy.sh)")
    import time

    from cernet_backends.reachy import ReachyBackend, _stop_sdk
    from cernet_backends.reachy.sdk import import_reachy_sdk

    rs = import_reachy_sdk()
    srv = ReachyBackend.simulation_server("127.0.0.1", 0, None, physics="mujoco")
    assert isinstance(srv.arm, PhysicsArm)
    port = srv.start()
    try:
        r = rs.ReachySDK("127.0.0.1", sdk_port=port)
        try:
            r.turn_on("l_arm")
            elbow = r.l_arm.l_elbow_pitch
            elbow.goal_position = -90.0
            time.sleep(1.0)
            x_on = r.l_arm.forward_kinematics()[:3, 3]
            assert 0.5 < elbow.present_position - (-90.0) < 15  # degrees: the servo holds it, sagging
            r.turn_off("l_arm")
            time.sleep(1.0)
            x_off = r.l_arm.forward_kinematics()[:3, 3]
            assert x_on[2] - x_off[2] > 0.01  # torque off: it falls (to the table)
        finally:
            _stop_sdk(r)
    finally:
        srv.stop()
    with pytest.raises(BackendError, match="physics"):
        ReachyBackend.simulation_server("127.0.0.1", 0, None, physics="rigid")


# --- `cernet evaluate --backend mujoco`: the physics column of Table III -------------------------
def test_evaluate_on_physics_adds_columns_beside_the_kinematic_one(tmp_path):
    from cernet_cli.data.dataset import load_dataset, save_dataset
    from cernet_cli.experiments.tables import EvaluateConfig, evaluate
    from cernet_cli.metrics.recovery import Perturbation
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    data = save_dataset(load_dataset("builtin").select("bem"), tmp_path / "three.npz")
    for p in "AD":
        train(TrainConfig(preset=p, seeds=1, epochs=3), str(data), out=tmp_path / "runs" / p)
    res = evaluate(
        [tmp_path / "runs" / "A", tmp_path / "runs" / "D"],
        str(data),
        "mujoco",
        out=tmp_path / "rep",
        config=EvaluateConfig(dmp=False, perturbation=Perturbation("push", 0.03, "x")),
    )
    ph = res["table3_physics"]
    assert ph["physics_backend"] == "mujoco" and ph["kinematic_backend"] == "sim"
    for k in "AD":
        v = ph["presets"][k]
        assert v["n_letters"] == 3 and v["n_seeds"] == 1 and v["closed_vs_open"]["n_closed"] == 3
        assert v["physics_closed_mean"] == res["table3_sim"][k]["mean"]
        assert v["physics_open_mean"] != v["physics_closed_mean"]  # feedback matters on a body
        assert v["kinematic_mean"] != v["physics_closed_mean"]
    assert {m for m in res["perturbation"]["modes"]} >= {"open_loop"}  # both modes, pushed
    assert res["perturbation"]["perturbation"]["kind"] == "push"
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "Table III on physics (mujoco)" in report and (tmp_path / "rep" / ph["figure"]).is_file()
    sim = evaluate(
        [tmp_path / "runs" / "A"], str(data), "sim", out=tmp_path / "rep_sim", config=EvaluateConfig(dmp=False, perturb=False)
    )
    assert sim["table3_physics"] is None  # the kinematic one alone: no extra column
