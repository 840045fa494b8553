"""``sim``: a Pinocchio + PlaCo kinematic simulator of the Reachy 2021 left arm.

Each tick: PlaCo IK (joint limits, bounded joint step) from the last joint goal towards the
commanded tip position, then simulated joint motion tracking that goal (first-order lag,
velocity limit, joint limits), and the observed tip position = FK of the simulated joints
(+ optional sensor noise).  The prediction is never fed back: only the joints are measured.

Time advances only in ``tick()``: as fast as possible unless ``realtime=true``.  When compliant,
a built-in ``Demonstrator`` (the simulated person, ``sim_world.py``) can move the arm along a trajectory, and
``push`` applies a physical disturbance.

    cernet record --backend sim -o variation=high -o noise=0.001 --letters abc --out data/
"""

from __future__ import annotations

from cernet_cli.constants import DT
from cernet_cli.robot.backend import ArmDescription, Features

from ..reachy2021 import REACH_ENVELOPE, TABLE_WORKSPACE
from ..sim_world import TIP_FRAME, URDF, SimArm, SimArmConfig, demonstrate
from ..simulated import SimulatedArmBackend
from .config import SimConfig

__all__ = ["SimBackend", "SimConfig"]


class SimBackend(SimulatedArmBackend):
    name = "sim"
    description = "Reachy 2021 left arm, kinematic simulator (Pinocchio + PlaCo), no hardware"
    features = Features(
        control_period=DT,
        can_move=True,
        can_compliant=True,
        simulated=True,
        can_push=True,
        can_demonstrate=True,
        workspace=TABLE_WORKSPACE,
        envelope=REACH_ENVELOPE,
        max_step_limit=0.05,
    )
    config_type = SimConfig  # the options (config.py)
    config: SimConfig
    requires = ("placo", "pinocchio")

    def __init__(self, **opts):
        super().__init__(**opts)
        self.arm: SimArm | None = None
        self.demo = None
        self._t = 0
        self.n_ticks = 0

    # --- lifecycle ---------------------------------------------------------------------------
    def connect(self) -> None:
        self.arm = SimArm(self.config.arm())
        self._demo_count = 0

    def arm_description(self) -> ArmDescription:
        kin = self.arm.kin if self.arm is not None else None
        if kin is not None:
            return ArmDescription(kin.urdf_path, kin.tip_frame)
        return ArmDescription(self.config.urdf or URDF, TIP_FRAME)

    def simulate_demonstrations(self, trajectories, variation="human", seed=None):
        """The simulated person performs each trajectory on a fresh simulated arm (``SimArm``'s
        default dynamics, this backend's sensor ``noise``); the measured tip positions, same shape."""
        arm = SimArm(SimArmConfig(noise=self.config.noise, seed=seed))
        return demonstrate(trajectories, variation, seed=seed, arm=arm, dt=self.features.control_period)
