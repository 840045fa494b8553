"""Import the $1 unistroke gesture logs (Wobbrock, Wilson and Li, UIST 2007) onto Reachy's table.

A log folder is laid out ``xml_logs/sNN/{slow,medium,fast}/<gesture>NN.xml``, one take per file::

    <Gesture Name="arrow01" Subject="5" Speed="medium" Number="1" NumPts="102" Millseconds="2293"
             Date="Friday, March 09, 2007" TimeOfDay="9:53:43 PM">
      <Point X="39" Y="230" T="119736569" />  ...

in screen pixels (y grows downwards) and milliseconds, sampled unevenly.  Each take is resampled
in time from its stamps (``SAMPLES`` points evenly spaced between its first and last stamp), put
upright (v up) and centred on its bounding box, and placed on the table by the PbDlib importer's
``pbdlib.place`` at one scale for every take (``PIXEL_M`` metres per pixel: the median gesture
is 9-10 cm), so the writing keeps the person's own speed profile inside a fixed writing time.
Labels are the gesture names (``arrow01`` -> ``arrow``).  Each take's record (``Dataset.takes``)
holds its subject (``s05``), speed, take number, wall-clock start (ISO 8601, the device's local
time), duration, point count and file (relative to the folder imported).

Files are read through ``cernet_cli.readers`` (a regular file, at most ``MAX_XML_BYTES``) and
parsed with expat directly, a DOCTYPE or an entity declaration refused (no entity expansion, no
external resource).  A broken file -- malformed or truncated XML, empty, too large, a declared
entity, a point that is not a finite number, a negative or non-increasing time, fewer than 2
points -- is skipped with one line naming it (``Dataset.metadata["skipped"]``) and the rest
import; a folder where nothing imports is an error.
"""

from __future__ import annotations

import datetime as _dt
import os
import re
from pathlib import Path
from xml.parsers import expat

import numpy as np

from cernet_cli import readers
from cernet_cli.constants import DT, FRAME, STEPS_PER_LETTER, TABLE_Z
from cernet_cli.data.format import Dataset, DatasetError
from cernet_cli.data.pbdlib import place

PIXEL_M = 0.001  # metres per screen pixel (gestures span 33-184 px: 3-18 cm, median 9-10 cm)
SAMPLES = 200  # evenly timed samples a take is resampled to before it is placed
MAX_XML_BYTES = 16 * 2**20  # one take (the largest $1 log is about 10 kB)
SPEEDS = ("slow", "medium", "fast")  # the speeds the subjects were asked for, in recording order


class _Refused(Exception):
    """One file that is skipped; the message says why."""


def parse_takes(text: str | None) -> set[int] | None:
    """``"1-3,7"`` -> {1, 2, 3, 7} (take numbers, from 1); None or empty: every take."""
    if text is None or not str(text).strip():
        return None
    out: set[int] = set()
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m or int(m.group(1)) < 1 or (m.group(2) and int(m.group(2)) < int(m.group(1))):
            raise DatasetError(f"--takes {text!r}: give take numbers from 1 and ranges like 1-3, e.g. '1-3,7'")
        out.update(range(int(m.group(1)), int(m.group(2) or m.group(1)) + 1))
    return out


def subject_id(text: str) -> str:
    """``"5"``, ``"05"``, ``"s05"`` or ``"S5"`` -> ``"s05"``; anything else as written."""
    m = re.fullmatch(r"\s*[sS]?0*(\d+)\s*", str(text))
    return f"s{int(m.group(1)):02d}" if m else str(text).strip()


def _names(text, what: str, allowed=None) -> set[str] | None:
    """A comma-separated selection (``"s05,s07"``) as a set; None or empty: everything."""
    if text is None or not str(text).strip():
        return None
    items = [t.strip().lower() for t in str(text).split(",") if t.strip()]
    if allowed is not None:
        bad = [t for t in items if t not in allowed]
        if bad:
            raise DatasetError(f"--{what} {', '.join(bad)}: choose from {', '.join(allowed)}")
    return {subject_id(t) for t in items} if what == "subject" else set(items)


def _number(attrs: dict, key: str, where: str) -> float:
    try:
        v = float(attrs[key])
    except KeyError:
        raise _Refused(f"{where} has no {key}") from None
    except ValueError:
        raise _Refused(f"{where}: {key}={readers.short(attrs[key], 30)} is not a number") from None
    if not np.isfinite(v):
        raise _Refused(f"{where}: {key}={attrs[key]} is not a finite number")
    return v


def _parse(data: bytes) -> tuple[dict, np.ndarray]:
    """The <Gesture> attributes and the (m, 3) X, Y, T points of one file's bytes."""
    if not data.lstrip(b"\xef\xbb\xbf").strip():
        raise _Refused("empty file")
    if b"<!DOCTYPE" in data or b"<!ENTITY" in data:
        raise _Refused("declares a DOCTYPE or an entity, which a $1 log never does (refused unparsed)")
    gesture: dict = {}
    points: list[tuple[float, float, float]] = []
    depth = [0]

    def start(name, attrs):
        depth[0] += 1
        if depth[0] == 1:
            if name != "Gesture":
                raise _Refused(f"its root element is <{readers.short(name, 30)}>, not <Gesture>")
            gesture.update(attrs)
        elif name == "Point":
            where = f"point {len(points) + 1}"
            points.append((_number(attrs, "X", where), _number(attrs, "Y", where), _number(attrs, "T", where)))

    def end(name):
        depth[0] -= 1

    def refuse(*_):
        raise _Refused("declares a DOCTYPE or an entity (refused: no entity is ever expanded)")

    p = expat.ParserCreate()
    p.StartElementHandler, p.EndElementHandler = start, end
    p.StartDoctypeDeclHandler = p.EntityDeclHandler = p.ExternalEntityRefHandler = refuse
    try:
        p.Parse(data, True)
    except expat.ExpatError as e:
        raise _Refused(f"not well-formed XML ({expat.ErrorString(e.code)} at line {e.lineno}): malformed or truncated") from None
    return gesture, np.array(points, dtype=np.float64).reshape(-1, 3)


def _when(attrs: dict) -> str | None:
    """``Date="Friday, March 09, 2007" TimeOfDay="9:53:43 PM"`` -> ``"2007-03-09T21:53:43"``."""
    date, tod = attrs.get("Date", "").strip(), attrs.get("TimeOfDay", "").strip()
    if not date:
        return None
    for fmt in ("%A, %B %d, %Y %I:%M:%S %p", "%A, %B %d, %Y %H:%M:%S", "%A, %B %d, %Y"):
        try:
            return _dt.datetime.strptime(f"{date} {tod}".strip(), fmt).isoformat()
        except ValueError:
            continue
    return None


def read_take(path: Path, rel: str) -> tuple[np.ndarray, str, dict]:
    """One take: its (SAMPLES, 2) evenly timed pixels (x right, y down), label and record.
    A broken file raises _Refused."""
    try:
        data = readers.read_bytes(path, "$1 gesture file", MAX_XML_BYTES, _Refused)
    except _Refused as e:  # readers names the path itself; the caller names it once
        raise _Refused(str(e).removeprefix(f"{path}: ")) from None
    attrs, pts = _parse(data)
    name = attrs.get("Name", "").strip() or Path(rel).stem
    label = re.sub(r"\d+$", "", name).strip() or name
    if len(pts) < 2:
        raise _Refused(f"{len(pts)} point(s); a take needs at least 2")
    if "NumPts" in attrs and attrs["NumPts"].strip().isdigit() and int(attrs["NumPts"]) != len(pts):
        raise _Refused(f"holds {len(pts)} points but its NumPts says {attrs['NumPts']}: truncated or edited")
    t = pts[:, 2]
    if t.min() < 0:
        raise _Refused(f"point {int(np.argmax(t < 0)) + 1} has a negative time T={t.min():g}")
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0)) + 2
        raise _Refused(f"time does not increase at point {k} (T={t[k - 2]:g} then {t[k - 1]:g})")
    even = np.linspace(t[0], t[-1], SAMPLES)
    xy = np.column_stack([np.interp(even, t, pts[:, 0]), np.interp(even, t, pts[:, 1])])
    folder_subject, folder_speed, _ = _guess(rel)
    number = re.search(r"(\d+)$", name)
    take_no = attrs.get("Number", "").strip()
    record = {
        "subject": subject_id(attrs["Subject"]) if attrs.get("Subject", "").strip() else folder_subject,
        "speed": attrs.get("Speed", "").strip().lower() or folder_speed,
        "take": int(take_no) if take_no.isdigit() else (int(number.group(1)) if number else None),
        "recorded_at": _when(attrs),
        "duration_s": round(float(t[-1] - t[0]) / 1000.0, 3),
        "points": int(len(pts)),
        "file": rel,
    }
    return xy, label, record


def _guess(rel: str) -> tuple[str | None, str | None, int | None]:
    """Subject, speed and take number from a file's place in the sNN/speed/<gesture>NN.xml layout."""
    parts = Path(rel).parts
    subject = next((subject_id(p) for p in parts[:-1] if re.fullmatch(r"[sS]\d+", p)), None)
    speed = next((p.lower() for p in parts[:-1] if p.lower() in SPEEDS), None)
    m = re.search(r"(\d+)$", Path(rel).stem)
    return subject, speed, int(m.group(1)) if m else None


def find_files(src: Path) -> list[tuple[Path, str]]:
    """The .xml files of a log folder (sNN/speed/*.xml, speed/*.xml or *.xml) or one .xml file,
    each with its path relative to ``src`` (sorted)."""
    if src.is_file():
        return [(src, src.name)]
    if not src.is_dir():
        raise DatasetError(f"{src}: no such folder (expected $1 gesture logs: xml_logs/sNN/speed/<gesture>NN.xml)")
    found = [p for pattern in ("*.xml", "*/*.xml", "*/*/*.xml") for p in src.glob(pattern)]
    return sorted(((p, str(p.relative_to(src))) for p in found), key=lambda f: f[1])


def is_dollar(src: Path) -> bool:
    """Whether ``src`` looks like $1 logs: an .xml file, or a folder with .xml files in it or up to
    two levels below (sNN/speed/)."""
    if src.is_file():
        return src.suffix.lower() == ".xml"
    return src.is_dir() and any(next(src.glob(p), None) is not None for p in ("*.xml", "*/*.xml", "*/*/*.xml"))


def _selected(record: dict, subjects, speeds, takes) -> bool:
    return (
        (subjects is None or record["subject"] in subjects)
        and (speeds is None or record["speed"] in speeds)
        and (takes is None or record["take"] in takes)
    )


def _order(item) -> tuple:
    rec = item[2]
    speed = SPEEDS.index(rec["speed"]) if rec["speed"] in SPEEDS else len(SPEEDS)
    return (rec["subject"] or "", speed, rec["speed"] or "", item[1], rec["take"] or 0, rec["file"])


def _check_selection(found: list, guesses: list, src: Path, subjects, speeds, takes) -> None:
    """Every subject, speed and take asked for is in the folder (else one line saying what is);
    ``guesses``: (subject, speed, take) of every file from its place in the folder."""
    for i, (key, asked) in enumerate((("subject", subjects), ("speed", speeds), ("take", takes))):
        have = {r[key] for _, _, r in found} | {g[i] for g in guesses}
        have.discard(None)
        missing = sorted(asked - have) if asked else []
        if missing:
            shown = ", ".join(str(v) for v in sorted(have, key=lambda v: (str(type(v)), v))) or "none"
            raise DatasetError(f"{src}: no take with {key} {', '.join(map(str, missing))} (it has {shown})")


def import_dollar(
    src: str | os.PathLike,
    steps: int = STEPS_PER_LETTER,
    subjects: str | None = None,
    speeds: str | None = None,
    takes: str | None = None,
    lifts: bool = True,
    dt: float = DT,
) -> Dataset:
    """Every take of a $1 log folder (the whole ``xml_logs``, one subject's or one speed's folder),
    or those of ``subjects`` ("s05,s07"), ``speeds`` ("medium") and ``takes`` ("1-3")."""
    src = Path(src)
    if int(steps) < 10:
        raise DatasetError(f"steps must be at least 10, got {steps}")
    want_subjects, want_speeds = _names(subjects, "subject"), _names(speeds, "speed", SPEEDS)
    want_takes = parse_takes(takes)
    files = find_files(src)
    if not files:
        raise DatasetError(f"{src}: no .xml files (expected $1 gesture logs: xml_logs/sNN/speed/<gesture>NN.xml)")
    found, skipped, guesses = [], [], [_guess(rel) for _, rel in files]
    for (path, rel), (subject, speed, number) in zip(files, guesses):  # what the selection rules out is never read
        if (
            (want_subjects and subject and subject not in want_subjects)
            or (want_speeds and speed and speed not in want_speeds)
            or (want_takes and number is not None and number not in want_takes)
        ):
            continue
        try:
            xy, label, record = read_take(path, rel)
        except _Refused as e:
            skipped.append({"file": rel, "why": str(e)})
            continue
        if _selected(record, want_subjects, want_speeds, want_takes):
            found.append((xy, label, record))
    _check_selection(found, guesses, src, want_subjects, want_speeds, want_takes)
    if not found:
        why = f"; {len(skipped)} file(s) refused, the first: {skipped[0]['file']}: {skipped[0]['why']}" if skipped else ""
        raise DatasetError(f"{src}: no take imported, nothing written{why}")
    return _dataset(sorted(found, key=_order), src, int(steps), lifts, dt, skipped)


def _dataset(found: list, src: Path, steps: int, lifts: bool, dt: float, skipped: list) -> Dataset:
    trajs = []
    for xy, _, _ in found:
        centre = (xy.min(0) + xy.max(0)) / 2
        uv = np.column_stack([xy[:, 0] - centre[0], centre[1] - xy[:, 1]])  # y down -> v up
        trajs.append(place(uv, steps, dt, lifts, scale=PIXEL_M))
    meta = {
        "source": f"dollar:{src.name}",
        "robot": "reachy2021",
        "frame": FRAME,
        "table_z": TABLE_Z,
        "dollar_m_per_pixel": PIXEL_M,
        "lifts": bool(lifts),
        "files_skipped": len(skipped),
        "skipped": skipped,
    }
    records = [dict(f[2]) for f in found]
    for r, k in zip(records, sittings(records)):
        r["sitting"] = k
    return Dataset(np.round(np.stack(trajs), 6), [f[1] for f in found], dt, meta, takes=records)


SPEEDS = ("slow", "medium", "fast")


def sittings(records: list[dict]) -> list[int]:
    """A sitting index per take: each subject's speeds, recorded one after another minutes apart
    (README of the logs), are that subject's sittings, numbered in the order they were recorded (the
    earliest recorded_at of each; slow, medium, fast where no time says)."""
    first: dict = {}
    for r in records:
        key = (r.get("subject"), r.get("speed"))
        t = r.get("recorded_at") or "~"  # no time: after every time
        first[key] = min(first.get(key, "~"), t)
    order: dict = {}
    for subject in {k[0] for k in first}:
        speeds = sorted(
            (k for k in first if k[0] == subject), key=lambda k: (first[k], SPEEDS.index(k[1]) if k[1] in SPEEDS else 3)
        )
        order.update({k: i for i, k in enumerate(speeds)})
    return [order[(r.get("subject"), r.get("speed"))] for r in records]
