"""The robot backend interface (entry-point group ``cernet.backends``; see registry.py for discovery).

A backend knows its robot and nothing of the model.  It moves the end effector towards a tip
target and reports the measured tip position, both in metres in the robot's base frame.  The
shared control loop (``cernet_cli.robot.loop``) adds what every robot needs: workspace bounds, a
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
import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cernet_cli.constants import DT, FRAME

NEUTRAL_WORKSPACE = ((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5))  # m, around the base frame's origin
DEFAULT_ENVELOPE = ((-1.5, -1.5, -1.5), (1.5, 1.5, 1.5))  # m: no arm cernet drives reaches further
HARD_MAX_STEP = 0.1  # m per tick: 2 m/s at 20 Hz, never more
# the largest magnitude a number option takes when it declares no bound of its own: an int64
# (a C library underneath) and far inside a float's range
MAX_OPTION_NUMBER = 2**63 - 1
SEED_MAX = 2**32 - 1  # a seed option's range, 0..2**32-1 (numpy's legacy seeding takes no more)


class BackendError(RuntimeError):
    """A robot problem the user can act on (not reachable, lost, refused a command...)."""


@dataclass(frozen=True)
class Features:
    """What a backend is and can do, as data."""

    control_period: float = DT  # seconds per control tick
    can_move: bool = True  # can follow tip targets (generate, perturb)
    can_compliant: bool = True  # can be made compliant for kinesthetic teaching
    simulated: bool = False  # time advances only when tick() is called
    physics: bool = False  # a body-level simulation (dynamics, contact): evaluate adds its columns
    can_push: bool = False  # can apply a physical push (perturb --kind push)
    can_demonstrate: bool = False  # has a built-in demonstrator that moves the compliant arm
    frame: str = FRAME  # base frame of observations and targets
    # default box (m), neutral: 1 m around the base frame's origin.  Every real backend should
    # declare its own (the Reachy arms use their table area, a Dynamixel arm its joint map's box).
    workspace: tuple[tuple[float, float, float], tuple[float, float, float]] = NEUTRAL_WORKSPACE
    max_step: float = 0.03  # default largest tip move per tick (m)
    # hard limits no option, joint map or --max-step can lift (robot.safety checks them): the
    # workspace must lie inside ``envelope`` (m) and the step per tick be at most ``max_step_limit``
    envelope: tuple[tuple[float, float, float], tuple[float, float, float]] = DEFAULT_ENVELOPE
    max_step_limit: float = HARD_MAX_STEP
    # the *measured* tip may leave the workspace box by this much (m) while the loop drives the
    # arm (a push, tracking lag); further out, the run stops safely
    box_tolerance: float = 0.10


@dataclass(frozen=True)
class ArmDescription:
    """What the 3-D view needs to draw the arm: a URDF and the frame of the end effector."""

    urdf: Path
    tip_frame: str | None = None


class Pacer:
    """Drift-free real-time pacing at a fixed period: ``wait()`` returns one period after the last
    one did (the first returns at once); fallen behind by more than a period, it resynchronises."""

    def __init__(self, period: float):
        self.period = float(period)
        self._next: float | None = None

    def reset(self) -> None:
        self._next = None

    def wait(self) -> None:
        now = time.perf_counter()
        if self._next is None:
            self._next = now
        self._next += self.period
        delay = self._next - now
        if delay > 0:
            time.sleep(delay)
        elif delay < -self.period:
            self._next = now


@dataclass(frozen=True)
class Option:
    """One backend option, for --help, `cernet backends` and checking --backend-opt.

    Values are checked against the default's kind (a bool option takes only true/false, a
    number option only a finite number) and against ``min`` / ``max`` / ``integer`` when given."""

    name: str
    default: Any
    help: str = ""
    min: float | None = None
    max: float | None = None
    integer: bool = False

    def check(self, value: Any, backend: str = "backend") -> Any:
        """``value`` if it fits this option, else a BackendError naming the option and the bound."""

        def bad(why: str):
            return BackendError(f"{backend} option {self.name}={value!r}: {why}")

        if isinstance(self.default, bool):
            if not isinstance(value, bool):
                raise bad("must be true or false")
            return value
        if isinstance(self.default, (int, float)) or self.min is not None or self.max is not None:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise bad("must be a number")
            if isinstance(value, float) and not math.isfinite(value):  # an int of any size is finite
                raise bad("must be finite")
            if self.integer and int(value) != value:
                raise bad("must be a whole number")
            if self.min is not None and value < self.min:
                raise bad(f"must be >= {_bound(self.min)}")
            if self.max is not None and value > self.max:
                raise bad(f"must be <= {_bound(self.max)}")
            if abs(value) > MAX_OPTION_NUMBER:  # an option with no bound of its own
                raise bad(f"must be within +-{MAX_OPTION_NUMBER}")
            return int(value) if self.integer else value
        if isinstance(self.default, str) and not isinstance(value, str):
            if isinstance(value, bool):  # `-o urdf=yes`: parse_options read it as a switch
                raise bad("must be text, not true/false")
            return str(value)  # `-o host=5`: the text it was written as
        return value


def option(default: Any, help: str = "", min: float | None = None, max: float | None = None, integer: bool = False) -> Any:
    """A field of a ``BackendConfig``: its default and, as for ``Option``, its help and bounds."""
    return field(default=default, metadata={"option": (help, min, max, integer)})


@dataclass(frozen=True)
class BackendConfig:
    """A backend's options, typed: one field per option, each declared with ``option(...)``.

    A subclass is the one declaration of its backend's options (``Backend.config_type``: the
    backend's ``options`` are derived from its fields, names and order kept) and is validated
    once, when built: every field given something other than its default is checked by its
    ``Option`` (coerced as ``Option.check`` does); a subclass adds checks across fields in its
    own ``__post_init__`` after calling this one.  ``backend`` names the backend in messages."""

    backend: ClassVar[str] = "backend"

    @classmethod
    def options(cls) -> tuple[Option, ...]:
        """The ``Option`` of each field, in the fields' order."""
        return tuple(Option(f.name, f.default, *f.metadata["option"]) for f in fields(cls))

    def __post_init__(self) -> None:
        for o in self.options():
            value = getattr(self, o.name)
            if value is not o.default:
                value = o.check(value, self.backend)
                if isinstance(o.default, float) and isinstance(value, int) and not isinstance(value, bool):
                    value = float(value)  # a float option given a whole number: its float
                object.__setattr__(self, o.name, value)

    def values(self) -> dict[str, Any]:
        """The options' values by name (what a recording's metadata keeps)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _bound(x: float) -> str:
    """A bound as a user writes it: a whole number in full (4294967295), others short (1e-06)."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else f"{x:g}"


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
    requires: ClassVar[tuple[str, ...]] = ()  # importable modules it needs
    extra: ClassVar[str | None] = None  # `pip install cernet[extra]` that brings them
    install: ClassVar[str | None] = None  # how to install them, when it is more than the extra
    # modules each way of reaching the robot needs on top of ``requires`` (e.g. a transport
    # option): `cernet backends` says which of them are usable here
    variants: ClassVar[dict[str, tuple[str, ...]]] = {}
    # the options as a typed dataclass (``BackendConfig``): set, it declares ``options`` and each
    # object gets ``self.config``, built and validated once from the options given
    config_type: ClassVar[type[BackendConfig] | None] = None

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        config_type = cls.__dict__.get("config_type")
        if config_type is not None:
            cls.options = config_type.options()

    def __init__(self, **opts):
        known = {o.name: o.default for o in self.options}
        unknown = sorted(set(opts) - set(known))
        if unknown:
            have = ", ".join(known) or "none"
            raise BackendError(f"backend {self.name!r} has no option {', '.join(unknown)} (options: {have})")
        if self.config_type is not None:
            self.config = self.config_type(**opts)
            self.opts = self.config.values()  # the values as the options say them (metadata, --json)
        else:
            by_name = {o.name: o for o in self.options}
            self.opts = {**known, **{k: by_name[k].check(v, self.name) for k, v in opts.items()}}
        self._pacer = Pacer(self.features.control_period)

    def reconfigure(self, **changes) -> None:
        """Change options after construction (a backend that picks a value itself, e.g. the port of
        the emulator it started): ``self.config`` and ``self.opts`` stay one."""
        self.config = replace(self.config, **changes)
        self.opts = self.config.values()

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
        self._pacer.period = self.features.control_period  # a backend may set its features in connect()
        self._pacer.wait()

    def reset_clock(self) -> None:
        self._pacer.reset()

    def push(self, offset: np.ndarray) -> None:
        """Physically push the tip by ``offset`` (m); only where features.can_push."""
        raise BackendError(f"backend {self.name!r} cannot be pushed; use --kind offset")

    def joint_positions(self) -> dict[str, float] | None:
        """Joint angles (rad) by name, when known (for visualisation)."""
        return None

    def arm_description(self) -> ArmDescription | None:
        """The arm's URDF and tip frame for the 3-D view, when the backend has one."""
        return None

    def external_forces(self) -> list[tuple[np.ndarray, np.ndarray]] | None:
        """Forces from outside acting on the arm during the last tick, for the 3-D view: a list of
        (point (3,) m, force (3,) N) in the base frame (a physics simulator's push)."""
        return None

    # --- a built-in demonstrator (only where features.can_demonstrate) ------------------------
    def start_demonstration(
        self, trajectory: np.ndarray, variation=None, seed: int | None = None, take: int | None = None
    ) -> Any:
        """Make the arm compliant and have a built-in demonstrator move it along ``trajectory``
        (T, 3) m, one step per ``tick()``: a simulated person for record and live infer.
        ``take``: the take's index in the recording it goes to (record passes how many takes the
        file holds), so that a resumed recording's person does not replay the takes on disk."""
        raise BackendError(f"backend {self.name!r} has no built-in demonstrator; move the arm by hand")

    def simulate_demonstrations(self, trajectories: np.ndarray, variation="human", seed: int | None = None) -> np.ndarray:
        """What the arm's sensors measure while the demonstrator performs each of ``trajectories``
        (B, T, 3) m, as fast as possible, without connecting (``infer --letter-trials``)."""
        raise BackendError(f"backend {self.name!r} cannot simulate demonstrations; use --from a recording or --live")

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

    @classmethod
    def missing_by_variant(cls) -> dict[str, list[str]]:
        """For each of ``variants``: the modules it needs that are not installed here."""
        return {v: [m for m in mods if importlib.util.find_spec(m.split(".")[0]) is None] for v, mods in cls.variants.items()}

    @classmethod
    def simulation_server(
        cls, host: str, port: int, trajectories: list | None, variation="human", seed: int = 0, delay: float = 3.0, **options
    ) -> Any:
        """A server that speaks this robot's own protocol with the simulator behind it, for
        ``cernet sim serve --as NAME``: an object with ``start() -> port``, ``stop()`` and ``counts``.
        ``trajectories`` are what a simulated person draws whenever the arm is made compliant."""
        raise BackendError(f"backend {cls.name!r} has no simulated server")

    @classmethod
    def install_command(cls) -> str | None:
        """The command that installs what ``missing()`` lists (``install``, else the extra's pip
        line), or None when the backend names none: the one source of every install hint that
        `cernet backends`, `cernet doctor` and a refused ``--backend`` print."""
        if cls.install:
            return cls.install
        if cls.extra:
            return f"pip install 'cernet[{cls.extra}]'"
        return None

    @classmethod
    def install_hint(cls) -> str:
        """How to install what ``missing()`` lists, as a clause of a sentence."""
        command = cls.install_command()
        return f"install it with: {command}" if command else "install the package that provides it"
