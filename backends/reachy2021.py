"""Facts about the Reachy 2021 arm that the simulator, the Reachy backend and its gRPC simulator share.

The arm description itself (URDF) is the project's own, written from Pollen Robotics'
Reachy 2021 joint table (checked against their URDF in tests/test_kinematics.py); the home pose
is the authors' (tip pose in the torso frame, row-major 4x4); the right arm is the left one
mirrored through the torso's y = 0 plane.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

URDF = Path(__file__).parent / "sim" / "reachy2021_left_arm.urdf"
TIP_FRAME = "left_tip"
JOINTS = ["l_shoulder_pitch", "l_shoulder_roll", "l_arm_yaw", "l_elbow_pitch", "l_forearm_yaw", "l_wrist_pitch", "l_wrist_roll"]

HOME_POSE_LEFT = np.array(
    [[-0.029, 0.284, -0.959, 0.346], [0.024, 0.959, 0.283, 0.247], [0.999, -0.015, -0.035, -0.319], [0.0, 0.0, 0.0, 1.0]]
)
MIRROR = np.diag([1.0, -1.0, 1.0, 1.0])  # left <-> right: y -> -y (a reflection of the torso frame)

# the left arm's table area (m, torso frame): every command is clipped to it
TABLE_WORKSPACE = ((0.0, -0.2, -0.6), (0.6, 0.6, 0.1))
# hard bound of any workspace (m): a box around what the 0.6 m arm reaches from its shoulder
REACH_ENVELOPE = ((-0.3, -0.9, -0.9), (0.9, 0.9, 0.6))


def home_pose(arm: str = "left") -> np.ndarray:
    """The home pose of ``arm``; the right arm's is the left one mirrored through y = 0."""
    return HOME_POSE_LEFT.copy() if arm == "left" else MIRROR @ HOME_POSE_LEFT @ MIRROR


def mirror_workspace(ws):
    """The right arm's box from the left arm's (y -> -y)."""
    (x0, y0, z0), (x1, y1, z1) = ws
    return (x0, -y1, z0), (x1, -y0, z1)
