"""File plumbing every floor uses: atomic writes, JSON written one way, the output lock, and the
regular-file check.  Every file the tool writes goes through here (``write_json``, ``write_npz``,
``write_text``, ``write_figure``, ``atomic_write``); tests/test_file_homes.py keeps it so.

The ground floor (it imports nothing of cernet_cli): model/, data/, training/, experiments/ and
cli/ write their files through it, so none of them imports another floor for its plumbing.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


class FileError(ValueError):
    """A path that is not what it must be (a ValueError: the CLI says it in one line, exit 2)."""


class Busy(FileError):
    """Another cernet process writes the same output."""


def regular_file(path: Path, what: str = "file", error: type[Exception] = FileError) -> Path:
    """``path`` if it is an existing regular file; a FIFO, device or socket would hang or lie
    (``error``: the exception type the caller's readers raise).  The one check is
    ``cernet_cli.readers.check_regular`` (decided from ``stat``, without opening the file)."""
    from cernet_cli.readers import check_regular

    return check_regular(path, what, error)


def atomic_write(path: Path, write, suffix: str | None = None) -> None:
    """``write(tmp)`` into a temporary file beside ``path``, then rename it over ``path``: an
    interrupted write never leaves half a file.  The file gets the usual umask permissions
    (mkstemp would leave it 0600).  ``suffix`` of the temporary name (np.savez needs ".npz")."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=suffix or path.suffix + ".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as e:  # say the file being written, not its temporary name
        if e.filename not in (None, tmp) or not e.strerror:
            raise
        raise OSError(e.errno, e.strerror, str(path)) from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _replaceable(path: Path) -> None:
    """``path`` is absent or a regular file (a symlink to one): a device, FIFO, socket or folder
    a user names is never replaced by a JSON file (the commands check their outputs before the
    work; this is the last guard of every ``write_json``).  ``atomic_write`` itself renames over
    whatever is there: cernet's own files in its folders (a calibration cache) are replaced."""
    import stat

    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as e:
        raise FileError(f"{path}: cannot write there ({e.strerror or e})") from None
    if not stat.S_ISREG(st.st_mode):
        what = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file (a device, FIFO or socket)"
        raise FileError(f"{path} is {what}; cernet writes only regular files and did not replace it")


def write_text(path: Path, text: str, own: bool = False) -> Path:
    """``text`` to ``path``, atomically, its folder made.  A path a user names is refused when it
    is a device, FIFO, socket or folder (``_replaceable``); ``own``: cernet's own file in its own
    folder (a run's run.json, a calibration cache), replaced whatever is there."""
    path = Path(path)
    if not own:
        _replaceable(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))
    return path


def write_npz(path: str | os.PathLike, arrays: dict, own: bool = False) -> Path:
    """``arrays`` (name -> array) as an uncompressed ``.npz`` (``np.savez``) at ``path``,
    atomically, its folder made; refused and ``own`` as for ``write_text``."""
    import numpy as np

    path = Path(path)
    if not own:
        _replaceable(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: np.savez(tmp, **arrays), suffix=".npz")  # np.savez appends .npz to other names
    return path


def write_figure(path: str | os.PathLike, fig, **savefig) -> Path:
    """A matplotlib figure to ``path`` (its format from the suffix, png by default), atomically:
    a full disk leaves the previous file or none, never half an image; refused as ``write_text``."""
    path = Path(path)
    _replaceable(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fmt = path.suffix.lstrip(".").lower() or "png"
    atomic_write(path, lambda tmp: fig.savefig(tmp, format=fmt, **savefig))
    return path


def json_default(o):
    """``json.dumps(default=...)`` for what results hold: numpy scalars and arrays, paths."""
    import numpy as np

    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def json_plain(data, unknown=None):
    """``data`` as the plain values its JSON holds (numpy, paths -> plain; tuples -> lists; NaN and
    infinity -> None): what ``json_text`` writes and a reader reads back.  ``unknown``: what an
    object JSON cannot hold becomes (``str``: its text; ``lambda v: None``: null); None: TypeError."""
    import json
    import math

    def default(o):
        try:
            return json_default(o)
        except TypeError:
            if unknown is None:
                raise
            return unknown(o)

    def clean(o):
        if isinstance(o, float):
            return o if math.isfinite(o) else None
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [clean(v) for v in o]
        return o

    return clean(json.loads(json.dumps(data, default=default)))  # numpy, paths -> plain (NaN kept), then cleaned


def json_text(data, indent: int | None = 2, unknown=None) -> str:
    """``data`` as strict JSON: NaN and infinity (a statistic of nothing) become ``null``, never
    the ``NaN`` tokens other JSON readers refuse (``json_plain``; ``unknown`` as there).  The one
    JSON serialiser of the tool: files, ``--json`` on stdout, JSON inside an ``.npz``."""
    import json

    return json.dumps(json_plain(data, unknown), indent=indent, allow_nan=False)


def write_json(path: str | os.PathLike | None, data, indent: int | None = 2, unknown=None, own: bool = False) -> Path | None:
    """``data`` as strict JSON (``json_text``) to ``path``, atomically, its folder made; ``path``
    None (an optional ``--json`` not given): nothing.  Every JSON file the tool and its benchmarks
    write goes through here (the CLI's ``--json``, evaluation.json, run.json, resume.json,
    sweep.json, a calibration, ``bench/*.py --json``); refused and ``own`` as for ``write_text``."""
    if path is None:
        return None
    return write_text(Path(path), json_text(data, indent, unknown) + "\n", own=own)


@contextmanager
def atomic_folder(path: str | os.PathLike):
    """Yield a new folder beside ``path`` to fill; when the block ends without an error it is renamed
    into place (an empty folder at ``path`` is replaced), else removed: an interrupted build leaves
    nothing half-written (a LeRobot export)."""
    import shutil

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    try:
        yield tmp
        os.chmod(tmp, 0o755)  # mkdtemp leaves it 0700
        if path.exists():
            path.rmdir()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def is_held(lock_path: str | os.PathLike) -> bool:
    """Another process holds ``lock_path`` (``output_lock``): a run is training there, a command is
    writing that folder, now."""
    import fcntl

    try:
        fd = os.open(lock_path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


@contextmanager
def output_lock(lock_path: str | os.PathLike, what: str):
    """Hold an exclusive lock (``fcntl.flock`` on ``lock_path``) while writing ``what``; a second
    writer is refused at once with a clear message.  The OS drops it if the process dies; a clean
    exit removes the lock file (while still holding it, so no one else is locking that file)."""
    import fcntl

    lock_path = Path(lock_path)
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise Busy(
                f"{what} is being written by another cernet process (pid {other}); wait for it to finish or use another --out"
            ) from None
        try:  # the file we locked may have been removed by its last holder
            same = os.stat(lock_path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield lock_path
    finally:
        try:
            lock_path.unlink()
        except OSError:
            pass
        os.close(fd)  # closing the descriptor releases the lock


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
