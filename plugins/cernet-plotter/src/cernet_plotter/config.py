"""The ``plotter`` backend's options, typed (``-o key=value``; ``cernet backends plotter`` lists them)."""

from __future__ import annotations

from dataclasses import dataclass

from cernet_cli.constants import TABLE_Z
from cernet_cli.robot.backend import BackendConfig, BackendError, option

PEN_MODES = ("z", "m3")
RELEASE_MODES = ("slp", "m18")


@dataclass(frozen=True)
class PlotterConfig(BackendConfig):
    backend = "plotter"

    port: str = option("", "serial port of the plotter, e.g. /dev/ttyUSB0 (required)")
    baud: int = option(115200, "serial baud rate")
    origin_x: float = option(0.15, "robot-frame x (m) of the plotter's X0")
    origin_y: float = option(0.03, "robot-frame y (m) of the plotter's Y0")
    scale: float = option(1.0, "plotter mm per robot-frame mm")
    bed_x: float = option(300.0, "X travel (mm)")
    bed_y: float = option(300.0, "Y travel (mm)")
    table_z: float = option(TABLE_Z, "robot-frame height of the paper (m)")
    pen: str = option("z", "pen mechanism: z (Z axis) or m3 (servo on the spindle output)")
    pen_threshold: float = option(0.003, "the pen is down within this height above table_z (m)")
    z_scale: float = option(0.25, "pen=z: Z mm per robot-frame mm of height")
    z_max: float = option(20.0, "pen=z: Z travel (mm), the pen's highest position")
    pen_lift: float = option(0.02, "pen=m3: the height reported while the pen is up (m)")
    pen_s: int = option(1000, "pen=m3: the S value of M3 that lowers the pen")
    max_feed: float = option(20000.0, "fastest feed rate sent (mm/min)")
    max_queue: int = option(4, "skip a tick's move while more than this many moves are still planned")
    release: str = option("slp", "how to switch the steppers off for recording: slp ($SLP) or m18 (M18/M17)")
    unlock: bool = option(True, "send $X when the plotter starts in alarm state")
    timeout: float = option(2.0, "seconds to wait for any GRBL reply")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.pen not in PEN_MODES:
            raise BackendError(f"plotter option pen must be one of {', '.join(PEN_MODES)}, got {self.pen!r}")
        if self.release not in RELEASE_MODES:
            raise BackendError(f"plotter option release must be one of {', '.join(RELEASE_MODES)}, got {self.release!r}")
        for k in ("scale", "bed_x", "bed_y", "z_scale", "z_max", "max_feed", "timeout"):
            if not float(getattr(self, k)) > 0:
                raise BackendError(f"plotter option {k} must be > 0, got {getattr(self, k)!r}")
