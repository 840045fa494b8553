"""Every file cernet reads goes through here: one set of checks instead of one patch per reader.

* the path is an existing **regular file** (a FIFO, device or socket is refused from its ``stat``,
  before any ``open`` that could block; the open itself is ``O_NONBLOCK`` and re-checked);
* its **size** is bounded before it is read (JSON, TOML, text), and an ``.npz``/zip archive's
  members are sized from its central directory before anything is inflated;
* parsed **JSON/TOML** is bounded in nesting depth (no RecursionError), holds no NaN/Infinity and
  no number beyond what a float or an int64 holds;
* **values** are taken with :func:`get` (type, finiteness, range; the message names the file and key);
* a **path named inside a file** (a LeRobot ``data_path``) stays inside its root (:func:`inside`);
* an **arm description** (a URDF, ``-o urdf=``) is bounded in bytes and in links (:func:`read_urdf`).

Every refusal is a :class:`ReadError` (a ``ValueError``: the CLI prints it as one line, exit 2) or
the ``error`` class the caller passes.  Only the standard library and numpy: importing it is cheap.
"""

from __future__ import annotations

import json
import math
import os
import stat
import zipfile
from pathlib import Path
from typing import Any

MAX_JSON_BYTES = 64 * 2**20  # a config, a summary, LeRobot metadata
MAX_TOML_BYTES = 2**20  # a joint map, a sweep grid
MAX_DEPTH = 32  # nesting of JSON/TOML objects and lists
MAX_INT = 2**63 - 1  # an integer in a file fits an int64
MAX_ARCHIVE_BYTES: int | None = None  # inflated .npz members, all together; None: CERNET_MAX_READ_MB (archive_limit)
MAX_READ_MB = (1, 10**7, 4096)  # CERNET_MAX_READ_MB: lowest, highest, default (MB)
MAX_MEMBERS = 4096  # files in one archive
MAX_TEXT = 200  # longest value quoted in a message
MAX_URDF_BYTES = 4 * 2**20  # an arm description (-o urdf=): the Reachy 2021 arm's is 3 kB
MAX_URDF_LINKS = 1000  # links (and joints) of one: PlaCo and MuJoCo build every one before anything runs


class ReadError(ValueError):
    """A file cernet will not read; the message names it and says why."""


class EnvError(ValueError):
    """An environment variable cernet reads holds a value it will not use (one line, exit 2)."""


def env_number(
    name: str, default: float, lo: float, hi: float, whole: bool = False, unit: str = "", unset: str | None = None
) -> float:
    """The environment variable ``name`` as a finite number in ``[lo, hi]`` (``whole``: an
    integer); unset or empty: ``default``.  Anything else is an :class:`EnvError` naming the
    variable, its value and its range (``unset``: what its absence means, default ``default``),
    where the value is used (never at import)."""
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        v = int(text) if whole else float(text)
    except ValueError:
        v = None
    if v is None or not math.isfinite(v) or not lo <= v <= hi:
        kind = "a whole number" if whole else "a number"
        shown = text if len(text) <= 40 else text[:37] + "..."
        raise EnvError(
            f"environment variable {name}={shown}: must be {kind}{unit} in {lo:g}..{hi:g} "
            f"(unset: {unset or f'{default:g}'}); fix or unset it"
        )
    return v


def archive_limit() -> int:
    """Bytes the members of one archive may inflate to: ``MAX_ARCHIVE_BYTES``, else
    ``CERNET_MAX_READ_MB`` megabytes (default 4096)."""
    if MAX_ARCHIVE_BYTES is not None:
        return MAX_ARCHIVE_BYTES
    lo, hi, default = MAX_READ_MB
    return int(env_number("CERNET_MAX_READ_MB", default, lo, hi, unit=" of megabytes") * 2**20)


def short(v: Any, n: int = 60) -> str:
    """``repr(v)``, cut to ``n`` characters for a one-line message."""
    try:
        r = repr(v)
    except (ValueError, RecursionError):  # an int too long for repr, a deep list
        r = f"<{type(v).__name__}>"
    return r if len(r) <= n else r[: n - 3] + "..."


def check_regular(path: str | os.PathLike, what: str = "file", error: type[Exception] = ReadError) -> Path:
    """``path`` if it names an existing regular file (symlinks followed); decided from ``stat``, so
    a FIFO or a device is refused without opening it."""
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except OSError as e:
        raise error(f"{path}: cannot read the {what} ({e.strerror or e})") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{path}: is a folder, expected a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: not a regular file (a FIFO, device or socket); give a {what}")
    return path


def read_bytes(
    path: str | os.PathLike, what: str = "file", limit: int = MAX_JSON_BYTES, error: type[Exception] = ReadError
) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (opened non-blocking, re-checked)."""
    path = check_regular(path, what, error)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as e:
        raise error(f"{path}: cannot open the {what} ({e.strerror or e})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):  # replaced between stat and open
            raise error(f"{path}: not a regular file (a FIFO, device or socket); give a {what}")
        if st.st_size > limit:
            raise error(f"{path}: {st.st_size / 1e6:.3g} MB, more than a {what} may be ({limit / 1e6:.3g} MB)")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(limit + 1)
    except OSError as e:
        raise error(f"{path}: cannot read the {what} ({e.strerror or e})") from None
    finally:
        os.close(fd)
    if len(data) > limit:
        raise error(f"{path}: more than a {what} may be ({limit / 1e6:.3g} MB)")
    return data


def read_text(
    path: str | os.PathLike, what: str = "file", limit: int = MAX_JSON_BYTES, error: type[Exception] = ReadError
) -> str:
    try:
        return read_bytes(path, what, limit, error).decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None


def read_urdf(path: str | os.PathLike, error: type[Exception] = ReadError) -> str:
    """The text of an arm description (a URDF) before PlaCo or MuJoCo is given it: a regular file
    (``read_bytes``: no FIFO, no device) of at most ``MAX_URDF_BYTES``, UTF-8, with at most
    ``MAX_URDF_LINKS`` links and as many joints, counted in the text before any XML parser runs (a
    20,000-link URDF took PlaCo more than 500 s)."""
    import re

    text = read_text(path, "URDF", MAX_URDF_BYTES, error)
    for tag in ("link", "joint"):
        n = len(re.findall(rf"<{tag}[\s/>]", text))
        if n > MAX_URDF_LINKS:
            raise error(f"{path}: {n:,} {tag}s, more than an arm description may have ({MAX_URDF_LINKS:,})")
    return text


def check_tree(obj: Any, where: str, max_depth: int = MAX_DEPTH, error: type[Exception] = ReadError) -> Any:
    """``obj`` (parsed JSON/TOML) if it nests at most ``max_depth`` deep and every number is finite
    and fits an int64 / a float; walked without recursion.  A refusal names the key."""
    stack: list[tuple[Any, tuple]] = [(obj, ())]
    while stack:
        v, at = stack.pop()
        if isinstance(v, (dict, list)):
            if len(at) >= max_depth:
                raise error(f"{where}: nested more than {max_depth} levels deep")
            items = v.items() if isinstance(v, dict) else enumerate(v)
            stack.extend((x, at + (k,)) for k, x in items)
        elif isinstance(v, bool) or v is None or isinstance(v, str):
            continue
        elif isinstance(v, int):
            if abs(v) > MAX_INT:
                raise error(f"{where}: {_key(at)}the number {short(v, 30)} is larger than cernet reads (an int64)")
        elif isinstance(v, float):
            if not math.isfinite(v):
                raise error(f"{where}: {_key(at)}holds {v}: not finite (NaN or infinity); every number must be finite")
    return obj


def _key(at: tuple) -> str:
    if not at:
        return ""
    text = "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in at).lstrip(".")
    return f"{short(text, 60).strip(chr(39))}: "


def _no_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def loads_json(text: str | bytes, where: str, max_depth: int = MAX_DEPTH, error: type[Exception] = ReadError) -> Any:
    """Parse JSON text: no NaN/Infinity tokens, bounded depth, one-line errors."""
    try:
        doc = json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise error(f"{where}: nested more than {max_depth} levels deep") from None
    except (ValueError, UnicodeDecodeError) as e:  # JSONDecodeError, int too long, NaN token
        raise error(f"{where} is not valid JSON ({str(e)[:MAX_TEXT]})") from None
    return check_tree(doc, where, max_depth, error)


def read_json(
    path: str | os.PathLike,
    what: str = "JSON file",
    limit: int = MAX_JSON_BYTES,
    kind: type | None = dict,
    error: type[Exception] = ReadError,
) -> Any:
    """A JSON file, checked (see :func:`loads_json`); ``kind``: the type the top level must have."""
    doc = loads_json(read_text(path, what, limit, error), str(path), error=error)
    if kind is not None and not isinstance(doc, kind):
        raise error(f"{path}: not a JSON {'object' if kind is dict else kind.__name__} ({what})")
    return doc


def read_jsonl(
    path: str | os.PathLike, what: str = "JSON lines file", limit: int = MAX_JSON_BYTES, error: type[Exception] = ReadError
) -> list[dict]:
    """A JSON-lines file whose every non-blank line is an object."""
    out = []
    for n, line in enumerate(read_text(path, what, limit, error).splitlines(), 1):
        if line.strip():
            doc = loads_json(line, f"{path} line {n}", error=error)
            if not isinstance(doc, dict):
                raise error(f"{path} line {n}: not a JSON object ({what})")
            out.append(doc)
    return out


def loads_toml(text: str, where: str, error: type[Exception] = ReadError, allow_nonfinite: bool = False) -> dict:
    import tomllib

    try:
        doc = tomllib.loads(text)
    except RecursionError:
        raise error(f"{where}: nested more than {MAX_DEPTH} levels deep") from None
    except (tomllib.TOMLDecodeError, ValueError) as e:
        raise error(f"{where}: not valid TOML ({str(e)[:MAX_TEXT]})") from None
    if allow_nonfinite:
        return doc
    return check_tree(doc, where, MAX_DEPTH, error)


def read_toml(
    path: str | os.PathLike, what: str = "TOML file", limit: int = MAX_TOML_BYTES, error: type[Exception] = ReadError
) -> dict:
    """A TOML file, checked like JSON (size, depth, finite numbers)."""
    return loads_toml(read_text(path, what, limit, error), str(path), error)


# --- values -------------------------------------------------------------------------------------
REQUIRED = object()
_KINDS = {
    "int": "a whole number",
    "number": "a number",
    "str": "text",
    "list": "a list",
    "dict": "a table/object",
    "bool": "true or false",
}


def is_kind(kind: str, v: Any) -> bool:
    if kind == "int":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "number":
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    return isinstance(v, {"str": str, "list": list, "dict": dict, "bool": bool}[kind])


def get(
    doc: dict,
    key: str,
    kind: str,
    where: str,
    default: Any = REQUIRED,
    lo: float | None = None,
    hi: float | None = None,
    error: type[Exception] = ReadError,
) -> Any:
    """``doc[key]`` checked to be ``kind`` ("int", "number", "str", "list", "dict", "bool") and, for
    numbers, within ``[lo, hi]``; ``default`` when absent (absent and no default: refused)."""
    if key not in doc:
        if default is REQUIRED:
            raise error(f"{where}: missing {key!r}")
        return default
    v = doc[key]
    if not is_kind(kind, v):
        raise error(f"{where}: {key} must be {_KINDS[kind]}, got {short(v)}")
    if kind in ("int", "number") and ((lo is not None and v < lo) or (hi is not None and v > hi)):
        rng = f"{'' if lo is None else f'{lo:g}'}..{'' if hi is None else f'{hi:g}'}"
        raise error(f"{where}: {key} must be in {rng}, got {short(v)}")
    return float(v) if kind == "number" else v


def settings(value: Any, cls: type, what: str) -> Any:
    """A function's one settings object: ``value``, or ``cls()`` (its defaults) for None; anything
    else (a dict of its fields, say) is a TypeError naming ``what`` ("options", "recognise(): scoring")."""
    if value is None:
        return cls()
    if not isinstance(value, cls):
        article = "an" if cls.__name__[0] in "AEIOU" else "a"
        raise TypeError(f"{what} must be {article} {cls.__name__}, got {type(value).__name__}")
    return value


def fields(doc: Any, where: str, spec: dict[str, Any], error: type[Exception] = ReadError) -> Any:
    """Check several keys of ``doc`` at once: ``spec`` maps a key (``"a.b"`` reaches into the table
    ``a``) to a kind, or to ``(kind, default)`` for an optional key, or ``(kind, default, lo, hi)``.
    -> ``doc``, unchanged; refusals name the file and the key."""
    if not isinstance(doc, dict):
        raise error(f"{where}: not an object/table, got {short(doc)}")
    for key, rule in spec.items():
        kind, default, lo, hi = (rule, REQUIRED, None, None) if isinstance(rule, str) else (tuple(rule) + (None, None))[:4]
        *outer, last = key.split(".")
        d = doc
        for k in outer:
            d = d.get(k, {})
            if not isinstance(d, dict):
                raise error(f"{where}: {k} must be {_KINDS['dict']}, got {short(d)}")
        get(d, last, kind, where, default=default, lo=lo, hi=hi, error=error)
    return doc


def number(v: Any, what: str, lo: float | None = None, hi: float | None = None, error: type[Exception] = ReadError) -> float:
    """``v`` as a finite float within ``[lo, hi]``, or ``error`` naming ``what``."""
    if not is_kind("number", v):
        raise error(f"{what} must be a finite number, got {short(v)}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise error(f"{what} must be in {'' if lo is None else f'{lo:g}'}..{'' if hi is None else f'{hi:g}'}, got {short(v)}")
    return float(v)


# --- paths and archives ---------------------------------------------------------------------------
def inside(root: str | os.PathLike, rel: str, where: str, error: type[Exception] = ReadError) -> Path:
    """``root / rel`` resolved, refused when it leaves ``root`` (an absolute path, ``..``, a symlink out)."""
    root_r = Path(root).resolve()
    if not isinstance(rel, str) or "\x00" in rel:
        raise error(f"{where}: a path must be text, got {short(rel)}")
    p = (root_r / rel).resolve()
    if Path(rel).is_absolute() or not p.is_relative_to(root_r):
        raise error(f"{where}: the path {short(rel)} leaves the folder {root}; cernet reads only files inside it")
    return p


def check_archive(
    path: str | os.PathLike, what: str = ".npz file", limit: int | None = None, error: type[Exception] = ReadError
) -> list[zipfile.ZipInfo]:
    """The members of a zip (``.npz``) archive, sized from its central directory before anything is
    inflated: refused when they would inflate to more than ``limit`` bytes (default
    ``archive_limit()``) or are too many.  (zipfile never inflates a member past the size the
    directory gives, so the directory's sizes bound what is read.)"""
    limit = archive_limit() if limit is None else limit
    path = check_regular(path, what, error)
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError) as e:
        raise error(f"{path}: not a readable {what} ({e})") from None
    if len(infos) > MAX_MEMBERS:
        raise error(f"{path}: {len(infos)} members, more than a {what} holds ({MAX_MEMBERS})")
    total = sum(i.file_size for i in infos)
    if total > limit:
        raise error(
            f"{path}: would inflate to {total / 1e9:.3g} GB, more than cernet reads "
            f"({limit / 1e9:.3g} GB; CERNET_MAX_READ_MB raises it)"
        )
    return infos
