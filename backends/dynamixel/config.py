"""The ``dynamixel`` backend's options, typed (``DynamixelConfig``: ``-o key=value``), and the
joint map of a Dynamixel arm (``ArmConfig``, the option ``config``): a TOML file naming the URDF, the tip frame and, per joint,
the servo ID, zero offset, direction, limits and protocol.

    [arm]
    urdf = "small_arm.urdf"          # relative to this file
    tip_frame = "tip"
    baudrate = 1000000               # optional
    workspace = [[0.05, -0.25, -0.05], [0.40, 0.25, 0.35]]   # optional box (m), base frame
    max_step = 0.02                  # optional, largest tip move per tick (m)

    [joints.shoulder_pitch]
    id = 2
    zero_offset_deg = 0.0            # servo angle (0 = tick 2048) when the joint is at 0
    direction = 1                    # +1, or -1 if the servo turns the other way
    limits_deg = [-90, 90]           # must lie inside the URDF limits and the servo's range
    protocol = 2.0                   # only Protocol 2.0 is spoken
    home_deg = 0.0                   # optional, used by home()

servo angle = direction * joint angle + zero offset;  ticks = 2048 + servo angle * 4096 / 2 pi.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cernet_cli import readers
from cernet_cli.robot.backend import BackendConfig, BackendError, option

from . import protocol as P

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


TRANSPORTS = ("serial", "can")
MAX_JOINT_STEP = 0.5  # rad per 50 ms tick (10 rad/s): the hard bound of max_joint_step
ON_CLOSE = ("release", "hold")


@dataclass(frozen=True)
class DynamixelConfig(BackendConfig):
    backend = "dynamixel"

    config: str = option("reachy2021_left", "joint map TOML: a path, or a bundled one (reachy2021_left, small_arm)")
    transport: str = option("serial", "serial (dynamixel-sdk) or can (CAN2DYNAMIXEL via python-can)")
    port: str = option("/dev/ttyUSB0", "serial port of the U2D2/USB adapter (serial transport)")
    baudrate: int = option(0, "serial baud rate (0: the joint map's, default 1000000)", min=0, max=10_500_000, integer=True)
    can_interface: str = option("socketcan", "python-can interface: socketcan, slcan, pcan, kvaser, virtual...")
    can_channel: str = option("can0", "python-can channel, e.g. can0, /dev/ttyACM0@1000000, PCAN_USBBUS1")
    can_bitrate: int = option(
        1_000_000,
        "CAN bit rate (interfaces that set it; socketcan is set with ip link)",
        min=1,
        max=8_000_000,  # CAN FD's fastest data phase
        integer=True,
    )
    timeout_ms: float = option(
        0.0, "wait for a reply at most this long (0: CAN 20 ms; serial the SDK's ~34 ms at 1 Mbit/s)", min=0, max=10_000
    )
    retries: int = option(1, "retries after a missed or corrupted reply before giving up", min=0, max=100, integer=True)
    max_joint_step: float = option(
        0.1, "largest joint move per tick (rad), on top of the loop's tip step", min=1e-4, max=MAX_JOINT_STEP
    )
    ik_iters: int = option(3, "PlaCo QP steps per tick", min=1, max=1000, integer=True)
    on_close: str = option("release", "release (torque off gently) or hold (keep holding the last pose)")
    release_s: float = option(0.5, "seconds over which on_close=release lowers the P gain before torque off", min=0, max=30)
    emulate: bool = option(False, "serve an emulated servo chain in-process instead of a real arm (try-out, tests)")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.transport not in TRANSPORTS:
            raise BackendError(f"dynamixel: transport must be one of {', '.join(TRANSPORTS)}, not {self.transport!r}")
        if self.on_close not in ON_CLOSE:
            raise BackendError(f"dynamixel: on_close must be one of {', '.join(ON_CLOSE)}, not {self.on_close!r}")


@dataclass(frozen=True)
class JointMap:
    name: str
    id: int
    zero_offset: float  # rad
    direction: int  # +1 / -1
    lower: float  # rad, joint space
    upper: float
    home: float | None = None  # rad

    def to_ticks(self, q: float) -> int:
        return P.rad_to_ticks(self.direction * q + self.zero_offset)

    def from_ticks(self, ticks: int) -> float:
        return (P.ticks_to_rad(ticks) - self.zero_offset) * self.direction


@dataclass(frozen=True)
class ArmConfig:
    path: Path
    urdf: Path
    tip_frame: str
    joints: tuple[JointMap, ...]
    baudrate: int = 1_000_000
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    max_step: float | None = None

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def ids(self) -> list[int]:
        return [j.id for j in self.joints]

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints])

    def label(self, dxl_id: int) -> str:
        for j in self.joints:
            if j.id == dxl_id:
                return f"servo ID {dxl_id} (joint {j.name})"
        return f"servo ID {dxl_id}"


def resolve(config: str | Path) -> Path:
    """A path, or the name of a bundled config (``reachy2021_left``, ``small_arm``)."""
    p = Path(config).expanduser()
    if p.is_file():
        return p
    bundled = CONFIG_DIR / (str(config) if str(config).endswith(".toml") else f"{config}.toml")
    if bundled.is_file():
        return bundled
    have = ", ".join(sorted(f.stem for f in CONFIG_DIR.glob("*.toml")))
    raise BackendError(f"dynamixel joint map {config!r} not found (a TOML path, or a bundled one: {have})")


def load_config(config: str | Path) -> ArmConfig:
    """The joint map at ``config``, every value checked (type, finite, range) through cernet's readers."""
    path = resolve(config)
    doc = readers.read_toml(path, "dynamixel joint map", error=BackendError)
    where = path.name
    arm = doc.get("arm")
    if not isinstance(arm, dict) or "urdf" not in arm or "tip_frame" not in arm:
        raise BackendError(f"{where}: needs an [arm] table with urdf and tip_frame")
    rel = readers.get(arm, "urdf", "str", f"{where} [arm]", error=BackendError)
    tip = readers.get(arm, "tip_frame", "str", f"{where} [arm]", error=BackendError)
    urdf = (path.parent / rel).resolve()
    if not urdf.exists():
        raise BackendError(f"{where}: arm description {rel!r} not found (looked at {urdf})")
    readers.check_regular(urdf, "URDF file", BackendError)
    raw = doc.get("joints")
    if not isinstance(raw, dict) or not raw:
        raise BackendError(f"{where}: needs [joints.<name>] tables (joint name -> servo ID ...)")
    joints, seen = [], {}
    for name, j in raw.items():
        jm = _joint(name, j, where)
        if jm.id in seen:
            raise BackendError(f"{where}: joints {seen[jm.id]!r} and {name!r} share servo ID {jm.id}")
        seen[jm.id] = name
        joints.append(jm)
    ws = readers.get(arm, "workspace", "list", f"{where} [arm]", default=None, error=BackendError)
    if ws is not None:
        try:
            ws = np.asarray(ws, dtype=float)
        except (ValueError, TypeError):
            ws = np.zeros(0)
        if ws.shape != (2, 3) or not np.all(np.isfinite(ws)) or not np.all(ws[0] < ws[1]):
            raise BackendError(f"{where}: workspace must be [[xmin, ymin, zmin], [xmax, ymax, zmax]]")
        ws = (tuple(ws[0].tolist()), tuple(ws[1].tolist()))
    baud = readers.get(arm, "baudrate", "int", f"{where} [arm]", default=1_000_000, lo=9600, hi=10_500_000, error=BackendError)
    step = readers.get(arm, "max_step", "number", f"{where} [arm]", default=None, error=BackendError)
    return ArmConfig(path, urdf, tip, tuple(joints), baud, ws, step)


def _joint(name: str, j, where: str) -> JointMap:
    """One [joints.<name>] table, checked."""
    if not isinstance(j, dict) or "id" not in j:
        raise BackendError(f"{where}: joint {name!r} needs an id")
    at = f"{where}: joint {name!r}"
    dxl_id = readers.get(j, "id", "int", at, lo=0, hi=P.MAX_ID, error=BackendError)
    protocol = readers.get(j, "protocol", "number", at, default=2.0, error=BackendError)
    if protocol != 2.0:
        raise BackendError(
            f"{at} uses Protocol {protocol}; cernet speaks Dynamixel Protocol 2.0 only (flash 2.0 firmware with Dynamixel Wizard)"
        )
    direction = j.get("direction", 1)
    if isinstance(direction, bool) or direction not in (1, -1):
        raise BackendError(f"{at}: direction must be 1 or -1, not {readers.short(direction)}")
    lim = j.get("limits_deg")
    if not (isinstance(lim, list) and len(lim) == 2 and all(readers.is_kind("number", v) for v in lim) and lim[0] < lim[1]):
        raise BackendError(
            f"{at}: limits_deg must be [lower, upper] (finite degrees) with lower < upper, got {readers.short(lim)}"
        )
    zero = readers.get(j, "zero_offset_deg", "number", at, default=0.0, lo=-360, hi=360, error=BackendError)
    home = readers.get(j, "home_deg", "number", at, default=None, lo=lim[0], hi=lim[1], error=BackendError)
    jm = JointMap(
        name,
        dxl_id,
        math.radians(zero),
        direction,
        math.radians(lim[0]),
        math.radians(lim[1]),
        None if home is None else math.radians(home),
    )
    for q in (jm.lower, jm.upper):
        t = jm.to_ticks(q)
        if not P.POSITION_MIN_TICK <= t <= P.POSITION_MAX_TICK:
            raise BackendError(
                f"{at}: limit {math.degrees(q):.1f} deg is tick {t}, "
                f"outside the servo's 0..4095 position range; shift zero_offset_deg"
            )
    return jm
