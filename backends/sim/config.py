"""The ``sim`` backend's options, typed (``-o key=value``; ``cernet backends sim`` lists them)."""

from __future__ import annotations

from dataclasses import dataclass

from cernet_cli.robot.backend import BackendConfig, option

from ..sim_world import TIP_FRAME, URDF, VARIATIONS, SimArmConfig, variation_gain
from ..simulated import seed_option


@dataclass(frozen=True)
class SimConfig(BackendConfig):
    backend = "sim"

    lag: float = option(0.03, "joint tracking time constant (s), first-order lag", min=0, max=10)
    max_velocity: float = option(3.0, "joint velocity limit (rad/s)", min=0, max=100)
    max_joint_step: float = option(0.2, "largest joint change per IK call (rad)", min=1e-6, max=1.0)
    ik_iters: int = option(2, "PlaCo QP steps per tick", min=1, max=1000, integer=True)
    noise: float = option(0.0, "sensor noise on the measured tip position (m, one sd)", min=0, max=0.05)
    variation: str | float = option("human", f"demonstrator variation: {'|'.join(VARIATIONS)} or a gain")
    seed: int | None = seed_option()
    realtime: bool = option(False, "pace ticks at the 20 Hz control period")
    urdf: str = option("", "arm description (default: the built-in Reachy 2021 left arm)")

    def __post_init__(self) -> None:
        super().__post_init__()
        variation_gain(self.variation)  # fail early on a bad level

    def arm(self) -> SimArmConfig:
        """The simulated arm these options describe."""
        return SimArmConfig(
            self.urdf or URDF, TIP_FRAME, lag=self.lag, max_velocity=self.max_velocity, noise=self.noise, seed=self.seed
        )
