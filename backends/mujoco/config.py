"""The ``mujoco`` backend's options, typed (``-o key=value``; ``cernet backends mujoco`` lists them).
``PhysicsArm`` (``arm.py``) is built from one of these too."""

from __future__ import annotations

from dataclasses import dataclass

from cernet_cli.constants import TABLE_Z
from cernet_cli.robot.backend import BackendConfig, option

from ..sim_world import VARIATIONS, variation_gain
from ..simulated import seed_option

# the table's top: 1 cm under the built-in alphabet's table (TABLE_Z), just under the lowest
# point of the paper's Reachy recordings (z = -0.4086 m): every recorded letter is above it
DEFAULT_TABLE_Z = round(TABLE_Z - 0.01, 6)  # -0.41, not -0.41000000000000003


@dataclass(frozen=True)
class MujocoConfig(BackendConfig):
    backend = "mujoco"

    noise: float = option(0.0, "sensor noise on the measured tip position (m, one sd)", min=0, max=0.05)
    latency: int = option(
        0, "control latency: a joint goal reaches the servos this many ticks later", min=0, max=20, integer=True
    )
    timestep: float = option(0.002, "physics time step (s)", min=1e-4, max=0.01)
    table_z: float = option(DEFAULT_TABLE_Z, "height of the table's top (m, torso frame)", min=-1.0, max=0.5)
    friction: float = option(0.3, "pen-table friction coefficient", min=0, max=2)
    gravity: bool = option(True, "gravity on (false: a weightless arm, for comparison)")
    max_joint_step: float = option(0.2, "largest joint change per IK call (rad)", min=1e-6, max=1.0)
    ik_iters: int = option(2, "PlaCo QP steps per tick", min=1, max=1000, integer=True)
    variation: str | float = option("human", f"demonstrator variation: {'|'.join(VARIATIONS)} or a gain")
    seed: int | None = seed_option()
    realtime: bool = option(False, "pace ticks at the 20 Hz control period")
    urdf: str = option("", "arm description (default: the built-in Reachy 2021 left arm)")

    def __post_init__(self) -> None:
        super().__post_init__()
        variation_gain(self.variation)  # fail early on a bad level
