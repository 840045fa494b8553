"""The robot backend interface, and how backends are found (entry-point group ``cernet.backends``).

A backend knows its robot and nothing of the model.  It moves the end effector towards a tip
target and reports the measured tip position, both in metres in the robot's base frame.  The
shared control loop (``cernet_cli.loop``) adds what every robot needs: workspace bounds, a
maximum step per tick, pacing, and leaving the arm safe on error or Ctrl-C.

Writing one::

    class MyArm(Backend):
        name = "myarm"
        features = Features(control_period=0.05, can_move=True, can_compliant=True)
        def connect(self): ...
        def observe(self): return np.array([x, y, z])
        def command(self, target): ...
        def set_compliant(self, on): ...
        def close(self): ...

and register it in your package's ``pyproject.toml``::

    [project.entry-points."cernet.backends"]
    myarm = "my_package:MyArm"
"""

from __future__ import annotations

import importlib.util
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, ClassVar

import numpy as np

from .constants import DT, FRAME

GROUP = "cernet.backends"


class BackendError(RuntimeError):
    """A robot problem the user can act on (not reachable, lost, refused a command...)."""


@dataclass(frozen=True)
class Features:
    """What a backend is and can do, as data."""
    control_period: float = DT          # seconds per control tick
    can_move: bool = True               # can follow tip targets (generate, perturb)
    can_compliant: bool = True          # can be made compliant for kinesthetic teaching
    simulated: bool = False             # time advances only when tick() is called
    can_push: bool = False              # can apply a physical push (perturb --kind push)
    can_demonstrate: bool = False       # has a built-in demonstrator that moves the compliant arm
    frame: str = FRAME                  # base frame of observations and targets
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] = (
        (0.0, -0.2, -0.6), (0.6, 0.6, 0.1))   # default box (m): the Reachy left arm's table area
    max_step: float = 0.03              # default largest tip move per tick (m)


@dataclass(frozen=True)
class Option:
    """One backend option, for --help, `cernet backends` and checking --backend-opt."""
    name: str
    default: Any
    help: str = ""


class Backend(ABC):
    """Base class of every robot, simulator or plugin.

    Lifecycle: ``connect`` (no prompts: interactive steps belong to the command), then any of
    ``home / observe / command / set_compliant / tick``, then ``close`` which must leave the arm
    safe (stopped, holding or smoothly compliant) and may be called more than once.  Use it as a
    context manager so ``close`` runs on every error and on Ctrl-C.
    """

    name: ClassVar[str] = "backend"
    description: ClassVar[str] = ""
    features: ClassVar[Features] = Features()
    options: ClassVar[tuple[Option, ...]] = ()
    requires: ClassVar[tuple[str, ...]] = ()   # importable modules it needs
    extra: ClassVar[str | None] = None         # `pip install cernet[extra]` that brings them

    def __init__(self, **opts):
        known = {o.name: o.default for o in self.options}
        unknown = sorted(set(opts) - set(known))
        if unknown:
            have = ", ".join(known) or "none"
            raise BackendError(f"backend {self.name!r} has no option {', '.join(unknown)} (options: {have})")
        self.opts = {**known, **opts}
        self._next_tick: float | None = None

    # --- what every backend implements -----------------------------------------------------
    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def observe(self) -> np.ndarray:
        """Measured tip position (3,) in metres, base frame."""

    @abstractmethod
    def command(self, target: np.ndarray) -> None:
        """Move the tip towards ``target`` (3,) m.  Called once per tick with an already-bounded target."""

    @abstractmethod
    def close(self) -> None: ...

    # --- optional ----------------------------------------------------------------------------
    def set_compliant(self, on: bool) -> None:
        if on:
            raise BackendError(f"backend {self.name!r} cannot be made compliant")

    def home(self) -> None:
        """Go to the home pose smoothly (default: nothing to do)."""

    def tick(self) -> None:
        """Let one control period pass.  Real robots: drift-free sleep.  Simulators: integrate."""
        period = self.features.control_period
        now = time.perf_counter()
        if self._next_tick is None:
            self._next_tick = now
        self._next_tick += period
        delay = self._next_tick - now
        if delay > 0:
            time.sleep(delay)
        elif delay < -period:           # fell behind by more than a tick: resynchronise
            self._next_tick = now

    def reset_clock(self) -> None:
        self._next_tick = None

    def push(self, offset: np.ndarray) -> None:
        """Physically push the tip by ``offset`` (m); only where features.can_push."""
        raise BackendError(f"backend {self.name!r} cannot be pushed; use --kind offset")

    def joint_positions(self) -> dict[str, float] | None:
        """Joint angles (rad) by name, when known (for visualisation)."""
        return None

    # --- context manager -----------------------------------------------------------------
    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    @classmethod
    def missing(cls) -> list[str]:
        """Modules this backend needs that are not installed here."""
        return [m for m in cls.requires if importlib.util.find_spec(m.split(".")[0]) is None]


# --- discovery -----------------------------------------------------------------------------
@dataclass
class BackendEntry:
    name: str
    value: str                      # "module:Class"
    dist: str | None
    _ep: Any = field(repr=False, default=None)

    def load(self) -> type[Backend]:
        try:
            cls = self._ep.load()
        except ImportError as e:
            raise BackendError(f"backend {self.name!r} could not be imported ({e}); "
                               f"{install_hint(self.name)}") from None
        if not (isinstance(cls, type) and issubclass(cls, Backend)):
            raise BackendError(f"entry point {self.name!r} = {self.value} is not a cernet Backend class")
        return cls


def install_hint(name: str) -> str:
    if name == "reachy":   # reachy-sdk itself goes in with --no-deps (mobile-base-sdk pins numpy<=1.26)
        return "install it with: bash scripts/install_reachy.sh (pip install 'cernet[reachy]' plus reachy-sdk==0.7.0 --no-deps)"
    if name == "dynamixel":
        return "install it with: pip install 'cernet[dynamixel]'"
    return "install the package that provides it"


def discover() -> dict[str, BackendEntry]:
    """Every backend registered under ``cernet.backends`` (nothing is imported)."""
    found = {}
    for ep in entry_points(group=GROUP):
        dist = getattr(getattr(ep, "dist", None), "name", None)
        found.setdefault(ep.name, BackendEntry(ep.name, ep.value, dist, ep))
    return dict(sorted(found.items()))


def parse_options(pairs: list[str] | None) -> dict[str, Any]:
    """``key=value`` strings -> dict, values parsed as bool/int/float/str."""
    opts: dict[str, Any] = {}
    for p in pairs or []:
        if "=" not in p:
            raise BackendError(f"backend option {p!r} must look like key=value")
        k, v = p.split("=", 1)
        opts[k.strip().replace("-", "_")] = _parse_value(v.strip())
    return opts


def _parse_value(v: str):
    if v.lower() in ("true", "yes", "on"):
        return True
    if v.lower() in ("false", "no", "off"):
        return False
    for t in (int, float):
        try:
            return t(v)
        except ValueError:
            pass
    return v


def get_backend_class(name: str) -> type[Backend]:
    entries = discover()
    if name not in entries:
        have = ", ".join(entries) or "none"
        raise BackendError(f"unknown backend {name!r}; installed backends: {have} (see `cernet backends`)")
    cls = entries[name].load()
    miss = cls.missing()
    if miss:
        hint = install_hint(name) if cls.extra in (None, name) else f"install it with: pip install 'cernet[{cls.extra}]'"
        raise BackendError(f"backend {name!r} needs {', '.join(miss)}, which is not installed; {hint}")
    return cls


def make_backend(name: str, opts: dict[str, Any] | None = None) -> Backend:
    """Instantiate (not connect) the backend ``name`` with options."""
    return get_backend_class(name)(**(opts or {}))
