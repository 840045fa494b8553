"""The `sim` backend: simulated joint motion, compliance, the demonstrator, pushes."""

from pathlib import Path

import numpy as np
import pytest

from cernet_backends.sim import SimBackend
from cernet_backends.sim_world import HOME_TIP, SimArm, SimArmConfig, demonstrate, variation_gain, varied_path
from cernet_cli.robot.backend import BackendError
from cernet_cli.robot.registry import get_backend_class

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
DATA = SHARED / "data" / "reachy_alphabet_26x100x3.npy"


def _letter():
    if DATA.exists():
        return np.load(DATA)[1].astype(float)  # the paper's 'b'
    t = np.linspace(0, 2 * np.pi, 100)
    return np.stack([0.3 + 0.05 * np.cos(t), 0.17 + 0.05 * np.sin(t), np.full(100, -0.4)], axis=1)


def test_registered_as_entry_point_and_home():
    assert get_backend_class("sim") is SimBackend
    with SimBackend() as b:
        b.home()
        np.testing.assert_allclose(b.observe(), HOME_TIP, atol=1e-6)
        assert set(b.joint_positions()) == set(b.arm.joint_names)


def test_joint_tracking_has_lag_and_velocity_limit():
    arm = SimArm(SimArmConfig(lag=0.1, max_velocity=1.0))
    goal = arm.q + 0.5
    arm.set_joint_goals(goal)
    q0 = arm.q.copy()
    arm.step(0.05)
    dq = arm.q - q0
    assert np.all(dq > 0) and np.abs(dq).max() <= 1.0 * 0.05 + 1e-12  # velocity limit
    for _ in range(200):
        arm.step(0.05)
    np.testing.assert_allclose(arm.q, arm.kin.clip(goal), atol=1e-6)
    fast = SimArm(SimArmConfig(lag=0.1, max_velocity=100.0))
    fast.set_joint_goals(fast.q + 0.01)
    q0 = fast.q.copy()
    fast.step(0.05)  # first-order lag: 1 - exp(-0.5) of the way
    np.testing.assert_allclose(fast.q - q0, 0.01 * (1 - np.exp(-0.5)), rtol=1e-6)


def test_joint_limits_and_measured_position_comes_from_joints():
    arm = SimArm(SimArmConfig(lag=0.0, max_velocity=1e3))
    arm.set_joint_goals(np.full(7, 10.0))
    arm.step(0.05)
    assert np.all(arm.q <= arm.kin.upper + 1e-12)
    np.testing.assert_allclose(arm.tip_position(), arm.kin.fk(arm.q))
    noisy = SimArm(SimArmConfig(noise=0.01, seed=0))
    d = np.array([noisy.tip_position() - noisy.true_tip_position() for _ in range(200)])
    assert 0.007 < d.std() < 0.013


def test_command_moves_through_ik_with_lag_not_teleport():
    with SimBackend(lag=0.1) as b:
        b.home()
        x0 = b.observe()
        target = x0 + np.array([0.0, 0.0, -0.02])
        b.command(target)
        b.tick()
        x1 = b.observe()
        assert 0.002 < np.linalg.norm(x1 - x0) < 0.018  # on the way, not there yet
        for _ in range(30):
            b.command(target)
            b.tick()
        np.testing.assert_allclose(b.observe(), target, atol=1e-4)


def test_compliant_arm_follows_the_hand_and_stiffening_holds():
    with SimBackend() as b:
        b.home()
        b.set_compliant(True)
        with pytest.raises(BackendError, match="compliant"):
            b.command(HOME_TIP)
        hand = HOME_TIP + [0.03, -0.02, -0.05]
        b.arm.move_hand(hand)
        for _ in range(5):
            b.tick()
        np.testing.assert_allclose(b.observe(), hand, atol=1e-4)
        b.set_compliant(False)
        for _ in range(10):
            b.tick()
        np.testing.assert_allclose(b.observe(), hand, atol=1e-4)


def test_push_displaces_then_servos_pull_back():
    with SimBackend(lag=0.05) as b:
        b.home()
        x0 = b.observe()
        b.push([0.03, 0, 0])
        b.tick()
        np.testing.assert_allclose(b.observe() - x0, [0.03, 0, 0], atol=1e-4)
        b.tick()
        d = np.linalg.norm(b.observe() - x0)
        assert 0.0 < d < 0.03
        for _ in range(20):
            b.tick()
        np.testing.assert_allclose(b.observe(), x0, atol=1e-5)


def test_demonstrator_levels_seeded_and_measured():
    ref = _letter()
    assert variation_gain("human") == 1.0 and variation_gain(0.5) == 0.5
    with pytest.raises(ValueError, match="variation"):
        variation_gain("wild")
    np.testing.assert_allclose(varied_path(ref, "none", seed=3), ref)
    np.testing.assert_allclose(varied_path(ref, "human", seed=3), varied_path(ref, "human", seed=3))
    assert not np.allclose(varied_path(ref, "human", seed=3), varied_path(ref, "human", seed=4))
    dev = {}
    for level in ("low", "human", "high"):
        paths = np.array([varied_path(ref, level, seed=s) for s in range(20)])
        dev[level] = np.sqrt(((paths - ref) ** 2).mean())
    assert dev["low"] < dev["human"] < dev["high"]
    assert 0.003 < dev["human"] < 0.04
    # what the sensors measured: the arm (FK of simulated joints) along the path
    obs = demonstrate(ref, "none", seed=0)
    assert obs.shape == ref.shape
    assert np.abs(obs - ref).max() < 2e-3
    batch = demonstrate(np.stack([ref, ref]), "human", seed=0)
    assert batch.shape == (2, 100, 3) and not np.allclose(batch[0], batch[1])
    np.testing.assert_allclose(batch[0], demonstrate(ref, "human", seed=0))


def test_bad_options():
    with pytest.raises(BackendError, match="no option"):
        SimBackend(nope=1)
    with pytest.raises(ValueError, match="variation"):
        SimBackend(variation="wild")
    with pytest.raises(BackendError, match="not connected"):
        SimBackend().observe()
