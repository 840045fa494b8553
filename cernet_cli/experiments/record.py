"""Kinesthetic recording (paper Sec. 4.1), the same code path on every backend.

For each letter: home -> compliant -> countdown (the person takes the arm to the start; the
simulator's demonstrator does it here) -> ``steps`` samples of ``observe()`` at the control
period (20 Hz), the arm moved by hand -> stiffen (hold) -> home.  Every finished letter is
written to disk at once (atomically, ``save_dataset``), so an interrupted recording keeps all the
finished letters and a second run resumes where it stopped.

On a simulator with a demonstrator (``features.can_demonstrate``), the person is simulated: it
moves the arm along the ``person_draws`` alphabet with the backend's variation.

Beside the tip positions, every sample keeps the joint positions (``backend.joint_positions()``,
where the backend reports them) and its timestamp (seconds since the letter's first sample:
the simulated clock on a simulator, the wall clock on a robot): the dataset's optional
``joints``/``joint_names``/``timestamps`` (see ``cernet_cli.data.dataset``).

The metadata says what made the takes: ``robot``, ``frame``, ``dt`` and ``sessions`` (per recording run
its backend, the backend's options, the simulated person's ``seed`` among them, and its first
take).  A recording resumes a file only on the same robot, frame and dt (``check_resume``).

Each take's record (the dataset's ``takes``) says when it was recorded: ``recorded_at``, the wall
clock at its first sample (ISO 8601 with the time zone), and ``sitting``, the recording run that made
it: 0 for a file's first, one more than the file's last for each resumed one
(``data.provenance.next_sitting``; the takes of a file recorded before sittings are sitting 0, with
no time).  Calibration leaves one sitting out where a file holds several (``inference.calibration``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from dataclasses import fields as dataclass_fields
from pathlib import Path
from typing import Callable

import numpy as np

from cernet_cli.constants import MIN_TAKE_EXTENT, STEPS_PER_LETTER
from cernet_cli.data.dataset import Dataset, DatasetError, load_dataset, save_dataset
from cernet_cli.data.provenance import next_sitting
from cernet_cli.data.truth import truth_array
from cernet_cli.readers import settings
from cernet_cli.robot.backend import Backend
from cernet_cli.robot.loop import ControlLoop

DEFAULT_NAME = "demonstrations.npz"
MIN_EXTENT = MIN_TAKE_EXTENT  # m: a take whose tip spans less than this on every axis drew nothing
RETAKES = 2  # a refused take is asked for again this many times, then the recording stops


def resolve_out(out: str | Path) -> Path:
    """``out`` a .npz file, or a folder (then ``folder/demonstrations.npz``)."""
    out = Path(out)
    if out.suffix == ".npz":
        return out
    if out.suffix and not out.is_dir():
        raise DatasetError(f"{out}: the output is a folder or a .npz file, not {out.suffix}")
    return out / DEFAULT_NAME


@dataclass
class RecordResult:
    path: Path | None
    dataset: Dataset | None
    recorded: list[str] = field(default_factory=list)  # letters recorded by this run
    skipped: list[str] = field(default_factory=list)  # already on disk (resume)
    interrupted: bool = False
    sitting: int | None = None  # the sitting of this run's takes (0: a new file; resumed: one more)

    def summary(self) -> dict:
        return {
            "path": str(self.path) if self.path else None,
            "recorded": self.recorded,
            "skipped": self.skipped,
            "interrupted": self.interrupted,
            "trajectories": 0 if self.dataset is None else len(self.dataset),
            "classes": [] if self.dataset is None else self.dataset.classes,
            "steps": None if self.dataset is None else self.dataset.steps,
            "sitting": self.sitting,
        }


def record_one(
    backend: Backend,
    steps: int = STEPS_PER_LETTER,
    person_draws: np.ndarray | None = None,
    countdown: Callable[[], None] | None = None,
    on_step: Callable[[int, np.ndarray], None] | None = None,
    loop: ControlLoop | None = None,
    log: dict | None = None,
    take: int | None = None,
) -> np.ndarray:
    """One kinesthetic demonstration: (steps, 3) measured tip positions (m).  Ctrl-C propagates.
    ``take``: its index in the recording (``Backend.start_demonstration``).

    ``log`` (a dict) receives ``joints`` (a list of name -> rad dicts, or None) and ``timestamps``
    (s since the first sample), one per sample."""
    loop = loop or ControlLoop(backend)
    out = np.empty((steps, 3))
    with loop.handed_over(person_draws, countdown, "record", take):
        start = time.perf_counter()
        for t in range(steps):
            out[t] = loop.observe()
            if log is not None:
                log_sample(log, backend, t, start)
            if on_step is not None:
                on_step(t, out[t])
            loop.tick()
    backend.home()
    return out


def take_extent(traj: np.ndarray) -> float:
    """The largest side (m) of the bounding box of a take's tip positions."""
    return float(np.ptp(np.asarray(traj, float), axis=0).max())


def _checked_take(backend, letter, take, min_extent, on_refused) -> tuple[np.ndarray, dict]:
    """``take()`` until its extent reaches ``min_extent`` (a take of nothing is refused, said and
    asked for again, ``RETAKES`` times); then a ``DatasetError`` says that nobody seems to draw."""
    for attempt in range(RETAKES + 1):
        traj, log = take()
        extent = take_extent(traj)
        if extent >= min_extent:
            return traj, log
        why = (
            f"the take of {letter!r} spans {extent * 100:.1f} cm, under the {min_extent * 100:g} cm floor "
            "(the arm barely moved); not saved"
        )
        if attempt < RETAKES and on_refused is not None:
            on_refused(letter, why + f", asking again ({attempt + 1}/{RETAKES})")
    raise DatasetError(
        f"{RETAKES + 1} takes of {letter!r} in a row moved less than {min_extent * 100:g} cm "
        f"on {backend.name!r}: is anyone moving the arm? (the finished letters are saved)"
    )


def log_sample(log: dict, backend: Backend, t: int, start: float) -> None:
    """Append the joint positions and the timestamp of sample ``t`` to ``log``; at the first sample,
    the wall clock (``recorded_at``, ISO 8601 with the time zone)."""
    if t == 0:
        log["recorded_at"] = wall_clock()
    log.setdefault("joints", []).append(backend.joint_positions())
    simulated = backend.features.simulated  # its clock: one control period per tick
    stamp = t * backend.features.control_period if simulated else time.perf_counter() - start
    log.setdefault("timestamps", []).append(stamp)


def wall_clock() -> str:
    """Now, as ISO 8601 with the local time zone (microseconds: takes of one recording sort by it)."""
    from datetime import datetime

    return datetime.now().astimezone().isoformat()


def take_records(old: Dataset | None) -> list[dict]:
    """The take records a resumed file goes on from: its own (each with a ``sitting``, 0 where it
    had none, and a ``recorded_at``, None where unknown), or one such record per take of a file from
    before records."""
    if old is None:
        return []
    recs = old.takes if old.takes is not None else [{} for _ in range(len(old))]
    return [{**r, "recorded_at": r.get("recorded_at"), "sitting": r.get("sitting") or 0} for r in recs]


def logged_arrays(log: dict) -> tuple[list[str] | None, np.ndarray | None, np.ndarray | None]:
    """(joint names, (T, J) joint positions, (T,) timestamps) of a ``log``; None where missing."""
    q = log.get("joints") or []
    names = list(q[0]) if q and q[0] else None
    if names is None or any(not s or list(s) != names for s in q):
        names = None
    joints = None if names is None else np.array([[s[n] for n in names] for s in q], dtype=float)
    stamps = np.asarray(log["timestamps"], dtype=float) if log.get("timestamps") else None
    return names, joints, stamps


class _Extras:
    """The optional per-step arrays of a recording, kept only while every trajectory has
    them, and the take records (``take_records``; this run's takes: ``sitting``)."""

    def __init__(self, old: Dataset | None = None, sitting: int = 0):
        self.names = None if old is None else old.joint_names
        self.joints = [] if old is None or old.joints is None else list(old.joints)
        self.stamps = [] if old is None or old.timestamps is None else list(old.timestamps)
        self.n = 0 if old is None else len(old)
        self.records, self.sitting = take_records(old), sitting

    def add(self, log: dict) -> None:
        self.records.append({"recorded_at": log.get("recorded_at"), "sitting": self.sitting})
        names, joints, stamps = logged_arrays(log)
        if joints is not None and (self.n == 0 or names == self.names):
            self.names = names
            self.joints.append(joints)
        if stamps is not None:
            self.stamps.append(stamps)
        self.n += 1

    def arrays(self) -> dict:
        full = len(self.joints) == self.n
        return {
            "joints": np.stack(self.joints) if full and self.n else None,
            "joint_names": self.names if full and self.n else None,
            "timestamps": np.stack(self.stamps) if len(self.stamps) == self.n and self.n else None,
            "takes": list(self.records) if self.n else None,
        }


def _save(ds: Dataset, path: Path, before: Dataset | None) -> None:
    """Write the recording so far; a full disk stops it, saying what the file still holds (``before``)."""
    try:
        save_dataset(ds, path)
    except OSError as e:
        held = "nothing" if before is None else f"{len(before)} demonstration(s) ({''.join(dict.fromkeys(before.labels))})"
        raise OSError(
            f"could not write {path} ({e.strerror or e}), so the recording stopped before the next letter; the file keeps {held}"
        ) from None


def _demonstrated(backend: Backend, person_draws, letters) -> Dataset | None:
    """What the backend's simulated person draws (one trajectory per letter), or None (a real person)."""
    if not backend.features.can_demonstrate:
        return None
    ref = load_dataset("builtin" if person_draws is None else person_draws).first_per_class()
    missing = [l for l in letters if l not in ref.classes]
    if missing:
        raise DatasetError(f"what the simulated person draws has no letter(s) {''.join(missing)}; it has {''.join(ref.classes)}")
    return ref


def recorded_with(ds: Dataset) -> dict:
    """What a recording was made on: its robot (the backend's name), frame and dt (s), where known."""
    return {"robot": ds.metadata.get("robot"), "frame": ds.metadata.get("frame"), "dt": ds.dt}


def _describe(what: dict) -> str:
    return ", ".join(f"{k} {v:g} s" if k == "dt" else f"{k} {v!r}" for k, v in what.items() if v is not None)


def check_resume(old: Dataset, path: Path, backend: Backend) -> None:
    """A recording holds the takes of one robot, frame and rate: resuming ``old`` on a backend that
    would change any of them (another robot's file, a sim file resumed on mujoco) is a DatasetError
    naming both, before any take."""
    have = recorded_with(old)
    now = {"robot": backend.name, "frame": backend.features.frame, "dt": float(backend.features.control_period)}
    differ = [
        k
        for k, v in have.items()
        if v is not None and (not math.isclose(float(v), now[k], rel_tol=1e-6) if k == "dt" else str(v) != now[k])
    ]
    if differ:
        raise DatasetError(
            f"{path} was recorded with {_describe(have)}; this recording is {_describe(now)}: resuming would "
            f"mix the two in one file ({' and '.join(differ)} {'differs' if len(differ) == 1 else 'differ'}); "
            "use another --out, or --fresh to replace it"
        )


def _resumed(path: Path, steps: int, backend: Backend) -> Dataset:
    """The recording this run resumes: the same number of steps, robot, frame and dt."""
    old = load_dataset(path)
    if old.steps != steps:
        raise DatasetError(f"{path} holds {old.steps}-step trajectories, not {steps}; use another --out")
    check_resume(old, path, backend)
    return old


def _sessions(metadata: dict) -> list:
    """The sessions a recording's metadata lists (none in a file from elsewhere)."""
    sessions = metadata.get("sessions")
    return list(sessions) if isinstance(sessions, list) else []


def _session(backend: Backend, old: Dataset | None) -> dict:
    """This run's entry in the metadata's ``sessions``: a resumed recording is a new sitting."""
    first = 0 if old is None else len(old)
    return {"backend": backend.name, "options": _plain(backend.opts), "first_take": first, "sitting": next_sitting(old)}


def _plain(opts: dict) -> dict:
    """Backend options as JSON values (a path given through the API is kept as its text)."""
    return {k: v if v is None or isinstance(v, (bool, int, float, str)) else str(v) for k, v in opts.items()}


def check_options(options, spec: dict, error: type[Exception]) -> None:
    """Check a settings dataclass once, when built: the fields in ``spec`` (``readers.fields``
    kinds: "bool", or (kind, default, lo[, hi])) have their kind and range (a whole number of
    numpy's type is kept as an int), every ``on_*`` / ``countdown`` field is None or callable;
    ``error`` names the class and the field."""
    from numbers import Integral

    from cernet_cli.readers import fields as typed

    where = type(options).__name__
    for name in spec:
        v = getattr(options, name)
        if isinstance(v, Integral) and not isinstance(v, (bool, int)):
            object.__setattr__(options, name, int(v))
    typed({n: getattr(options, n) for n in spec}, where, spec, error)
    for f in dataclass_fields(options):
        hook = getattr(options, f.name)
        if (f.name.startswith("on_") or f.name == "countdown") and hook is not None and not callable(hook):
            raise error(f"{where}: {f.name} must be a function or None, got {type(hook).__name__}")


@dataclass(frozen=True)
class RecordOptions:
    """How a recording runs and what it calls (``record``), checked once when built (a
    ``DatasetError`` names the field).

    ``repeats`` demonstrations of each letter; ``resume``: keep (and skip) the ones already in the
    output file; ``metadata`` added to the dataset's; a take whose tip spans less than
    ``min_extent`` m is refused.  Hooks: ``countdown(letter, k)`` before a take (the person takes
    the arm to the start), ``on_letter(letter, k)`` as take k of a letter starts, ``on_step(t, x)``
    per sample, ``on_refused(letter, why)`` when a take is refused, ``on_saved(letter, k, n)`` once
    take k of a letter is on disk (the file then holds ``n`` takes)."""

    repeats: int = 1
    resume: bool = True
    metadata: dict | None = None
    min_extent: float = MIN_EXTENT
    countdown: Callable[[str, int], None] | None = None
    on_letter: Callable[[str, int], None] | None = None
    on_step: Callable[[int, np.ndarray], None] | None = None
    on_refused: Callable[[str, str], None] | None = None
    on_saved: Callable[[str, int, int], None] | None = None

    def __post_init__(self) -> None:
        spec = {"repeats": ("int", 1, 1), "resume": "bool", "min_extent": ("number", MIN_EXTENT, 0)}
        check_options(self, spec if self.metadata is None else {**spec, "metadata": "dict"}, DatasetError)


def record(
    backend: Backend,
    letters,
    steps: int = STEPS_PER_LETTER,
    out: str | Path | None = None,
    person_draws: str | Path | Dataset | None = None,
    options: RecordOptions | None = None,
) -> RecordResult:
    """Record ``options.repeats`` demonstrations of each letter on a connected ``backend``.

    ``person_draws`` (``builtin``, a dataset path or a Dataset): what the simulated person draws;
    needed on a simulator, ignored on a real robot (the person there is real).  With ``out``,
    each finished demonstration is saved at once and existing ones are kept (``resume``).
    ``options`` (a ``RecordOptions``; None: its defaults): the repeats, resume, metadata, the
    extent floor and the hooks.  Ctrl-C stops after saving every finished letter (``interrupted``
    in the result).  A take whose tip spans less than ``min_extent`` m is refused
    (``on_refused(letter, why)``) and asked for again; after ``RETAKES`` more a ``DatasetError``
    stops the recording.
    """
    o = settings(options, RecordOptions, "options")
    repeats, countdown, on_step = o.repeats, o.countdown, o.on_step
    letters = list(dict.fromkeys(letters))
    if not letters:
        raise DatasetError("no letters to record")
    if steps < 2:  # repeats: checked by RecordOptions
        raise DatasetError("need steps >= 2")
    ref = _demonstrated(backend, person_draws, letters)
    path = resolve_out(out) if out is not None else None
    trajs: list[np.ndarray] = []
    labels: list[str] = []
    meta = {
        "robot": backend.name,
        "frame": backend.features.frame,
        "source": f"cernet record --backend {backend.name}",
        "dt": backend.features.control_period,
        **(o.metadata or {}),
    }
    old = _resumed(path, steps, backend) if path is not None and path.exists() and o.resume else None
    session = _session(backend, old)
    if old is not None:
        trajs, labels = list(old.trajectories.astype(np.float64)), list(old.labels)
        meta = {**old.metadata, **meta, "sessions": [*_sessions(old.metadata), session]}
    else:
        meta["sessions"] = [session]
    extras = _Extras(old, session["sitting"])  # per take too: its recorded_at and sitting
    result = RecordResult(path, old, sitting=session["sitting"])  # what the file holds until the next save
    loop = ControlLoop(backend)

    def save():
        if not trajs:
            return None
        ds = Dataset(np.stack(trajs), labels, backend.features.control_period, meta, **extras.arrays())
        if path is not None:
            _save(ds, path, result.dataset)
        result.dataset = ds
        return ds

    save()
    try:
        for letter in letters:
            have = labels.count(letter)
            if have >= repeats:
                result.skipped.append(letter)
                continue
            for k in range(have, repeats):
                if o.on_letter is not None:
                    o.on_letter(letter, k)
                r = None if ref is None else truth_array(ref, [letter], steps)[0]
                cd = None if countdown is None else (lambda l=letter, i=k: countdown(l, i))

                def take(r=r, cd=cd):
                    log: dict = {}
                    return record_one(backend, steps, r, cd, on_step, loop, log=log, take=len(trajs)), log

                traj, log = _checked_take(backend, letter, take, o.min_extent, o.on_refused)
                extras.add(log)
                trajs.append(traj)
                labels.append(letter)
                save()
                if o.on_saved is not None:
                    o.on_saved(letter, k, len(trajs))
            result.recorded.append(letter)
    except KeyboardInterrupt:
        result.interrupted = True
    meta["clipped"] = loop.stats.clipped
    return result
