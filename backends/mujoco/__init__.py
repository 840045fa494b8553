"""``mujoco``: the Reachy 2021 left arm as a body in MuJoCo (gravity, servos, a table, a pen).

The physics model is built at run time from the arm's URDF (``model.build``: the project's
Reachy 2021 left arm, or ``-o urdf=PATH``), with the masses and inertias of ``model.INERTIALS``
for links that have none, the torso fixed, a table whose top is at ``table_z`` and a pen tip (a
sphere on the tip frame) in contact with it.  Every joint is held by a model of its actual
Dynamixel servo (``servos.py``: ROBOTIS datasheet numbers, firmware default gains).

Each tick: the same PlaCo IK as ``sim`` from the last joint goal towards the commanded tip, the
goals go to the servos (``latency`` ticks later), then 50 ms of physics; the measured tip is the
tip site of the simulated state (+ optional sensor ``noise``).  Compliant (record, live infer):
the servos' torque is off and the simulated person (``sim_world.py``) guides the tip by hand.
A push (``perturb --kind push --size S``) is a force on the tip, during each pushed tick, of the
size that would move the held tip by S metres statically against the servos' stiffness.

    cernet generate --backend mujoco --model runs/F --letters abc
    cernet perturb --backend mujoco --model runs/F --kind push --size 0.03
"""

from __future__ import annotations

from dataclasses import replace

from cernet_cli.constants import DT
from cernet_cli.robot.backend import ArmDescription, Features

from ..reachy2021 import REACH_ENVELOPE, TABLE_WORKSPACE, TIP_FRAME, URDF
from ..sim_world import demonstrate
from ..simulated import SimulatedArmBackend
from .config import DEFAULT_TABLE_Z, MujocoConfig

__all__ = ["MujocoBackend", "MujocoConfig", "DEFAULT_TABLE_Z"]


class MujocoBackend(SimulatedArmBackend):
    name = "mujoco"
    description = "Reachy 2021 left arm as a body in MuJoCo: gravity, Dynamixel servo models, a table, a pen"
    features = Features(
        control_period=DT,
        can_move=True,
        can_compliant=True,
        simulated=True,
        physics=True,
        can_push=True,
        can_demonstrate=True,
        workspace=TABLE_WORKSPACE,
        envelope=REACH_ENVELOPE,
        max_step_limit=0.05,
    )
    config_type = MujocoConfig  # the options (config.py)
    config: MujocoConfig
    requires = ("mujoco", "placo", "pinocchio")
    extra = "mujoco"

    def __init__(self, **opts):
        super().__init__(**opts)
        self.arm = None
        self.demo = None
        self._t = 0
        self.n_ticks = 0
        self._demo_count = 0

    # --- lifecycle ---------------------------------------------------------------------------
    def _make_arm(self, seed=None):
        from .arm import PhysicsArm

        return PhysicsArm(self.config if seed is None else replace(self.config, seed=seed))

    def connect(self) -> None:
        self.arm = self._make_arm()
        self._demo_count = 0

    def external_forces(self):
        """The push acting during the last tick, for the 3-D view: [(tip point, force N)]."""
        arm = self.arm
        if arm is None or not arm.last_force.any():
            return []
        return [(arm.true_tip_position(), arm.last_force.copy())]

    def arm_description(self) -> ArmDescription:
        kin = self.arm.kin if self.arm is not None else None
        if kin is not None:
            return ArmDescription(kin.urdf_path, kin.tip_frame)
        return ArmDescription(self.config.urdf or URDF, TIP_FRAME)

    def simulate_demonstrations(self, trajectories, variation="human", seed=None):
        """The simulated person performs each trajectory on a fresh physics arm (this backend's
        options); the measured tip positions, same shape."""
        arm = self._make_arm(seed=seed)
        return demonstrate(trajectories, variation, seed=seed, arm=arm, dt=self.features.control_period)
