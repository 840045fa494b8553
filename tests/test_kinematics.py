"""ArmKinematics: the project's Reachy 2021 left arm against its joint table
(backends/sim/reachy2021_left_arm.urdf) and Pollen Robotics' Reachy 2021 URDF (../shared/reference)."""

from pathlib import Path

import numpy as np
import pytest

from cernet_backends.kinematics import ArmKinematics
from cernet_backends.reachy2021 import JOINTS, URDF
from cernet_cli.robot.backend import BackendError

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
REFERENCE = SHARED / "reference" / "reachy2021_nomesh.urdf"


@pytest.fixture(scope="module")
def kin():
    return ArmKinematics(URDF, "left_tip")


def test_chain_and_limits_follow_the_spec(kin):
    assert kin.base_frame == "torso"
    assert kin.joint_names == JOINTS
    deg = np.degrees
    np.testing.assert_allclose(deg(kin.lower), [-150, -10, -90, -125, -100, -45, -45], atol=1e-3)
    np.testing.assert_allclose(deg(kin.upper), [90, 180, 90, 0, 100, 45, 45], atol=1e-3)


def test_spec_checkpoints(kin):
    np.testing.assert_allclose(kin.fk(np.zeros(7)), [0, 0.202, -0.6475], atol=1e-9)
    q = np.zeros(7)
    q[3] = -np.pi / 2
    np.testing.assert_allclose(kin.fk(q), [0.3675, 0.202, -0.28], atol=1e-9)
    T = kin.fk_pose(q)
    np.testing.assert_allclose(T[:3, 3], kin.fk(q))
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


@pytest.mark.skipif(not REFERENCE.exists(), reason="../shared/reference/reachy2021_nomesh.urdf not present")
def test_fk_matches_the_reference_urdf_on_random_joints(kin):
    ref = ArmKinematics(REFERENCE, "left_tip", joints=JOINTS, base_frame="torso")
    np.testing.assert_allclose(ref.fk(np.zeros(7)), [0, 0.202, -0.6475], atol=1e-9)
    rng = np.random.default_rng(0)
    # the reference rounds some limits (e.g. 1.57 for 90 deg): sample inside both
    lo, hi = np.maximum(kin.lower, ref.lower), np.minimum(kin.upper, ref.upper)
    for q in rng.uniform(lo, hi, size=(200, 7)):
        np.testing.assert_allclose(kin.fk_pose(q), ref.fk_pose(q), atol=1e-9)
    np.testing.assert_allclose(kin.lower, ref.lower, atol=2e-3)
    np.testing.assert_allclose(kin.upper, ref.upper, atol=2e-3)


def test_ik_reaches_reachable_targets_and_respects_limits(kin):
    rng = np.random.default_rng(1)
    q0 = np.array([0, 0, 0, -np.pi / 2, 0, 0, 0.0])
    for _ in range(20):
        q_true = np.clip(q0 + rng.normal(0, 0.3, 7), kin.lower, kin.upper)
        target = kin.fk(q_true)
        q = q0.copy()
        for _ in range(30):
            q = kin.ik(q, target)
        assert np.linalg.norm(kin.fk(q) - target) < 1e-5
        assert np.all(q >= kin.lower - 1e-9) and np.all(q <= kin.upper + 1e-9)


def test_ik_bounded_step_and_unreachable_target(kin):
    q0 = np.array([0, 0, 0, -np.pi / 2, 0, 0, 0.0])
    q = kin.ik(q0, [0.2, 0.2, -0.2], max_joint_step=0.01)
    assert np.abs(q - q0).max() <= 0.01 + 1e-12
    q = q0.copy()
    for _ in range(50):  # far out of reach: stays finite, inside limits
        q = kin.ik(q, [2.0, 2.0, 2.0])
    assert np.all(np.isfinite(q)) and np.all(q <= kin.upper + 1e-9) and np.all(q >= kin.lower - 1e-9)
    assert np.linalg.norm(kin.fk(q)) < 0.8


def test_bad_inputs(kin, tmp_path):
    with pytest.raises(ValueError, match="7 joint angles"):
        kin.fk(np.zeros(6))
    with pytest.raises(BackendError, match="no frame"):
        ArmKinematics(URDF, "right_tip")
    with pytest.raises(BackendError, match="no such URDF"):
        ArmKinematics(tmp_path / "none.urdf", "left_tip")
    with pytest.raises(BackendError, match="no joint"):
        ArmKinematics(URDF, "left_tip", joints=["l_elbow", "l_arm_yaw"])
