"""The ``reachy`` backend's options, typed (``-o key=value``; ``cernet backends reachy`` lists them)."""

from __future__ import annotations

from dataclasses import dataclass

from cernet_cli.robot.backend import BackendConfig, BackendError, option

ARMS = ("left", "right")
ON_CLOSE = ("release", "hold")


@dataclass(frozen=True)
class ReachyConfig(BackendConfig):
    backend = "reachy"

    host: str = option("reachy.local", "the robot's address (127.0.0.1 for `cernet sim serve --as reachy`)")
    port: int = option(50055, "the SDK's gRPC port", min=1, max=65535, integer=True)
    arm: str = option("left", "left | right (the right arm's home pose and workspace mirror the left)")
    timeout: float = option(3.0, "seconds an SDK call may take before the robot is declared lost", min=0.01, max=60)
    home_duration: float = option(2.0, "seconds of the minimum-jerk move home", min=0.1, max=60)
    on_close: str = option("release", "release (turn_off_smoothly) | hold (stay stiff)")
    release_s: float = option(2.0, "seconds of the torque ramp of turn_off_smoothly on close", min=0, max=30)
    max_joint_step: float = option(30.0, "largest joint change (deg) one command may ask for", min=0.01, max=90)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.arm not in ARMS:
            raise BackendError(f"reachy option arm must be left or right, got {self.arm!r}")
        if self.on_close not in ON_CLOSE:
            raise BackendError(f"reachy option on_close must be release or hold, got {self.on_close!r}")
