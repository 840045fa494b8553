"""What every command shares: options, the console, one readable error message."""

from __future__ import annotations

import enum
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape

from cernet_cli.constants import MAX_STEPS


class _Console(Console):
    """Rich's console for text that holds the user's paths and labels: user text is escaped where it
    is printed (``rich.markup.escape``); should some still carry markup that does not parse (a label
    ``[/]``), it prints as plain text instead of raising MarkupError after the work is done.
    Highlighting is off: rich's highlighter is quadratic (a 100k-character label took minutes)."""

    def render_str(self, text, *args, **kwargs):
        from rich.errors import MarkupError

        try:
            return super().render_str(text, *args, **kwargs)
        except MarkupError:
            return super().render_str(text, *args, **{**kwargs, "markup": False})


console = _Console(stderr=True, emoji=False, highlight=False)  # ":abc" in a message is text, not an emoji
out = _Console(emoji=False, highlight=False)


# The ranges of the non-training commands' options, in one place (training's are TrainConfig's):
# name -> (lowest, highest).  ``ranged(name)`` gives typer's min/max, and for floats a callback that
# refuses NaN (click's FloatRange lets it through: every comparison with NaN is false).
RANGES: dict[str, tuple[float, float]] = {
    "steps": (2, MAX_STEPS),  # steps per letter (generate, record, data import)
    "step": (0, MAX_STEPS - 1),  # a step index (perturb --start/--end)
    "seconds": (0.0, 3600.0),  # a wait (record --countdown, sim serve --delay)
    "duration": (0.0, 7 * 86400.0),  # sim serve --duration
    "metres": (0.0, 1.0),  # a disturbance size, a tolerance, a tip step
    "count": (1, 100_000),  # trials, repeats, restarts, hypotheses
    "iters": (1, 10_000),  # iterations, a window, an update period
    "band": (0, MAX_STEPS),
    "weight": (0.0, 1e6),  # a cost weight, an offset prior
    "rate": (0.0, 1e3),  # a step size on C, a temperature
    "probability": (0.0, 1.0),
    "window_fraction": (0.0, 0.9),  # a window as a fraction of the steps observed
    "seed": (0, 2**32 - 1),
}


def _finite(value):
    import math

    if isinstance(value, float) and not math.isfinite(value):
        raise typer.BadParameter(f"{value} is not a finite number")
    return value


def ranged(name: str, floats: bool = False) -> dict:
    """``typer.Option(..., **ranged("steps"))``: the range of RANGES[name] (floats: NaN refused too)."""
    lo, hi = RANGES[name]
    return {"min": lo, "max": hi, **({"callback": _finite} if floats else {})}


class Device(str, enum.Enum):
    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


def resolve_device(d: "Device | str") -> str:
    """``cernet_cli.compute.resolve_device`` of a --device value (a bad one as a usage error)."""
    from cernet_cli.compute import resolve_device as resolve

    try:
        return resolve(d.value if isinstance(d, Device) else d)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None


ThreadsOpt = Annotated[
    Optional[int],
    typer.Option(
        "--threads",
        min=1,
        help="CPU threads for torch. Default: 1, or all free cores for a large batch (e.g. F x 10 seeds) "
        "on an otherwise idle machine; intra-op threads on a busy machine only wait for each other "
        "(10-19x slower measured). OMP_NUM_THREADS / CERNET_THREADS also set it.",
    ),
]


def _check_json_path(path: Optional[Path]) -> Optional[Path]:
    """--json is checked before any work: not a folder, its folder writable."""
    if path is None or str(path) == "-":
        return path
    try:
        check_output_file(Path(path))
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    return path


JsonOpt = Annotated[
    Optional[Path], typer.Option("--json", help="Write a machine-readable summary (JSON) here.", callback=_check_json_path)
]
DeviceOpt = Annotated[Device, typer.Option(help="Where to compute: auto picks a GPU when torch sees one.")]
ModelOpt = Annotated[
    Path, typer.Option("--model", "-m", help="A run folder from `cernet train` (its best seed) or a .safetensors checkpoint.")
]
SeedSelOpt = Annotated[
    Optional[int], typer.Option("--model-seed", help="Which seed of a run folder (default: the lowest-loss one).")
]
BackendOpt = Annotated[str, typer.Option("--backend", "-b", help="Robot or simulator (see `cernet backends`).")]
BackendOptsOpt = Annotated[
    Optional[list[str]],
    typer.Option("--backend-opt", "-o", help="Backend option key=value (repeatable), e.g. -o host=127.0.0.1."),
]


def letters_or_all(mem, letters: str | None) -> list[str]:
    """``--letters``: 'abc' (single-character classes) or 'a,b,c'; default every class of the model.
    Unknown letters: one clear error naming the model's classes."""
    if not letters:
        return list(mem.classes)
    labels = list(dict.fromkeys(letters)) if all(len(c) == 1 for c in mem.classes) else letters.split(",")
    mem.class_ids(labels)
    return labels


def refuse_renamed(given: dict) -> None:
    """One line naming the new spelling when a renamed option was given by its old one: ``given``
    maps each old spelling to (its new spelling, the value typed or None), e.g.
    ``{"--recipe": ("--settings", old_recipe)}``; the old option stays declared, hidden, for this."""
    for old, (new, value) in given.items():
        if value is not None:
            raise ValueError(f"{old} is now {new}: {new} {value}")


def write_json(path: Path | None, data) -> None:
    """A command's ``--json`` output (``cernet_cli.files.write_json``), and a line saying where."""
    from cernet_cli.files import write_json as write

    if write(path, data) is not None:
        console.print(f"[dim]wrote {escape(str(path))}[/]")


def user_errors():
    """Exception types that are the user's to fix: shown as one line, exit code 2.  OSError covers
    a full disk, a read-only folder or a missing file: the environment, not a bug.  A checkpoint's
    error (``model.checkpoint.CheckpointError``) is a ValueError: that module is not imported here,
    it imports torch (seconds on a busy machine, after a lost robot too)."""
    from cernet_cli.data.dataset import DatasetError
    from cernet_cli.robot.backend import BackendError

    return (DatasetError, BackendError, OSError, ValueError)


@contextmanager
def friendly_errors():
    """One line and exit 2 for the user's errors; Ctrl-C, SIGTERM and SIGHUP stop the same way
    (cernet_cli.signals): finished work is kept by the command, exit 130 / 143 / 129."""
    from cernet_cli import signals
    from cernet_cli.viz.sinks import take_late_errors

    take_late_errors()
    with signals.handle_stops():
        try:
            yield
        except KeyboardInterrupt as e:
            _late(take_late_errors())
            console.print(f"[yellow]{'interrupted' if not isinstance(e, signals.Stopped) else e}[/]", soft_wrap=True)
            raise typer.Exit(signals.exit_code(e)) from None
        except typer.Exit:
            _late(take_late_errors())
            raise
        except user_errors() as e:
            _late(take_late_errors())
            console.print(f"[bold red]error:[/] {escape(error_text(e))}".replace("\n", " "), soft_wrap=True)
            raise typer.Exit(2) from None
        if _late(take_late_errors()):  # a sink that failed on closing (--rerun save on a full disk)
            raise typer.Exit(2 if signals.pending() is None else signals.exit_code())
        if signals.pending() is not None:  # a stop held back while the arm was made safe
            raise typer.Exit(signals.exit_code())


def _late(errors: list[str]) -> bool:
    for e in errors:
        console.print(f"[bold red]error:[/] {escape(e)}", soft_wrap=True)
    return bool(errors)


def error_text(e: BaseException) -> str:
    """The one line of a user error; an OSError with a file says the file and the reason in words
    ("[Errno 28] No space left on device" alone does not say where)."""
    import errno

    if isinstance(e, OSError) and e.strerror and e.filename and len(e.args) == 2:
        text = (
            f"cannot write {e.filename}: {e.strerror}"
            if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EROFS)
            else f"{e.filename}: {e.strerror}"
        )
        if e.errno in (errno.ENOSPC, errno.EDQUOT):
            text += " (free some space; the files written before it are kept: cernet writes each one whole or not at all)"
        return text
    return str(e)


def stopped_exit() -> typer.Exit:
    """The exit of a command that stopped cleanly on Ctrl-C / SIGTERM / SIGHUP (130 / 143 / 129)."""
    from cernet_cli import signals

    return typer.Exit(signals.exit_code())


def check_output_file(path: Path) -> None:
    """Before any work: ``path`` can be written as a file (not a folder, nor a device, FIFO or
    socket, nor a symlink to one: those are never replaced; its folder writable, a file can be made
    there)."""
    import os

    path = Path(path)
    _check_names(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder; give a file name")
    if path.exists() and not path.is_file():
        raise ValueError(f"{path} is {_kind(path)}, not a regular file; cernet writes only regular files")
    parent = _existing_parent(path.parent)
    if not parent.is_dir():
        raise ValueError(f"{path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ValueError(f"{path}: not writable here")
    _probe(parent, str(path))


def _kind(path: Path) -> str:
    """What a path that is neither a folder nor a regular file is, in words."""
    import os
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return "not a regular file"
    kinds = [
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISREG, "an existing file"),
    ]
    what = next((w for test, w in kinds if test(mode)), "not a regular file")
    if Path(path).is_symlink():
        return "a symlink to " + ("a file" if what == "an existing file" else what)
    return what


def _probe(folder: Path, what: str) -> None:
    """A file can be made in ``folder`` (what atomic writes do): a folder that says it is writable
    but makes no file (/proc, a read-only mount seen by root) is refused before the work."""
    import os
    import tempfile

    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".cernet-probe-")
    except OSError as e:
        raise ValueError(f"{what}: cannot create a file in {folder} ({e.strerror or e})") from None
    os.close(fd)
    os.unlink(tmp)


def _check_names(path: Path) -> None:
    """Every part of ``path`` short enough for the file system (NAME_MAX, usually 255 bytes), checked
    before any stat (which raises ENAMETOOLONG)."""
    import os

    try:
        limit = os.pathconf(".", "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):
        limit = 255
    long = [p for p in Path(path).parts if len(os.fsencode(p)) > limit]
    if long:
        raise ValueError(
            f"{path}: the name {long[0][:40]}... is {len(os.fsencode(long[0]))} bytes, more than this "
            f"file system allows ({limit})"
        )


def check_output_dir(path: Path | None, need_bytes: int = 0) -> None:
    """Before any work: ``path`` is (or can become) a writable folder with ``need_bytes`` free (None: no folder)."""
    import os
    import shutil

    if path is None:
        return
    path = Path(path)
    _check_names(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path} is {_kind(path)}; give a folder")
    parent = _existing_parent(path)
    if not parent.is_dir():
        raise ValueError(f"--out {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"--out {path}: {parent} is not writable")
    _probe(parent, f"--out {path}")
    free = shutil.disk_usage(parent).free
    if need_bytes and free < need_bytes:
        raise ValueError(f"--out {path}: only {free / 1e6:.1f} MB free there, the results need about {need_bytes / 1e6:.1f} MB")


@contextmanager
def output_folder(out: Path | None, what: str):
    """A command's --out folder (None: none) checked, then held by this process while the command
    writes it: a second command writing into the same folder is refused at once, as train and record
    refuse theirs (the one lock, run_layout.LOCK; the OS drops it if the process dies)."""
    if out is None:
        yield None
        return
    from cernet_cli.files import output_lock
    from cernet_cli.run_layout import LOCK

    check_output_dir(out)
    out, made = Path(out), not Path(out).exists()
    try:
        with output_lock(out / LOCK, f"{what} {out}"):
            yield out
    finally:
        if made:  # a folder this command made and wrote nothing into (it was refused) is not left behind
            try:
                out.rmdir()
            except OSError:
                pass


@contextmanager
def run_folder(out: Path, overwrite: bool = False, what: str = "run folder", resume: bool = False):
    """``out`` as the folder of one run, locked while it runs: a second run into it is refused
    (another process holds it) and so is a folder holding an earlier run, unless ``overwrite``
    (which clears that run's files; a folder holding anything else is never cleared) or
    ``resume`` (which keeps an unfinished run's files, so that training goes on from them)."""
    from cernet_cli.files import output_lock
    from cernet_cli.run_layout import LOCK, foreign_files
    from cernet_cli.run_layout import RESUME_META as META_FILE

    check_output_dir(out)
    with output_lock(Path(out) / LOCK, f"{what} {out}"):
        present = [p for p in Path(out).iterdir() if p.name != LOCK]
        unfinished = (Path(out) / META_FILE).exists()
        if resume:
            if not unfinished:
                raise ValueError(
                    f"--resume: {out} holds no unfinished run ({META_FILE} is written every "
                    "--save-every epochs and on Ctrl-C; a finished run has none)"
                )
            yield Path(out)
            return
        if present and not overwrite:
            hint = (
                "it holds an unfinished run: --resume goes on from its last checkpoint"
                if unfinished
                else "a run folder is one run"
            )
            raise ValueError(
                f"--out {out} already holds a run ({len(present)} file(s)); {hint}; "
                f"give a new folder, or --overwrite to replace it"
            )
        foreign = foreign_files(out)
        if foreign:
            raise ValueError(
                f"--out {out} holds files that are not a cernet run ({', '.join(foreign[:3])}); "
                f"--overwrite clears only run folders: give another --out"
            )
        for p in present:
            p.unlink()
        yield Path(out)


def _existing_parent(p: Path) -> Path:
    p = Path(p).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


RerunOpt = Annotated[
    str,
    typer.Option(
        "--rerun",
        help="Watch it live in Rerun: off | save:PATH.rrd | spawn | "
        "connect[:URL] | serve[:PORT] (this machine only) | serve:0.0.0.0:PORT (every interface; see docs/rerun.md).",
    ),
]
