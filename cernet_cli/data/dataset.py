"""The one trajectory dataset format, its importers and its checks.

A dataset is an ``.npz`` file holding
  trajectories  (K, T, 3) float32, metres, in the robot's base frame
  labels        (K,) unicode strings (class name of each trajectory; classes may repeat)
  dt            () float, seconds per step
  metadata      () unicode: a JSON object (robot, frame, source, date, ...)
and, optionally (written by ``cernet record`` and read back when present; older files without
them still load):
  joints        (K, T, J) float32, radians: the joint positions measured with each sample
  joint_names   (J,) unicode: the backend's joint names, unique, in the order of ``joints``
  commands      (K, T, 3) float32, metres: the commanded tip target at each step, where one was sent
  timestamps    (K, T) float64, seconds since each trajectory's first sample, non-decreasing
  takes         () unicode: a JSON list of one object per trajectory (who drew it, when, ...: strings,
                numbers, booleans or null), written by importers that know them (``data/dollar.py``)
and is always read with ``allow_pickle=False``.  Importers turn the paper's raw ``(K, T, 3)``
``.npy`` (labels a-z) and folders of several demonstrations per class into this format.
"""

from __future__ import annotations

import datetime as _dt
import os
import zipfile
from pathlib import Path

import numpy as np

from cernet_cli import readers
from cernet_cli.constants import DT, FRAME, LETTERS
from cernet_cli.data.format import (  # noqa: F401 -- the in-memory dataset, imported from here by every reader
    EXTRAS,
    Dataset,
    DatasetError,
    content_hash,
    validate_extras,
    validate_trajectories,
)


def regular_file(path: Path, what: str = "file") -> Path:
    """``cernet_cli.readers.check_regular``, raising DatasetError (what the data readers raise)."""
    return readers.check_regular(path, what, DatasetError)


def check_npy_header(fh, path: Path, available: int) -> None:
    """Refuse an .npy whose header claims more data than the file holds (before allocating)."""
    from numpy.lib import format as npf

    try:
        version = npf.read_magic(fh)
        read = npf.read_array_header_1_0 if version == (1, 0) else npf.read_array_header_2_0
        shape, _, dtype = read(fh, max_header_size=10_000)  # type: ignore[call-arg]
    except (ValueError, OSError, EOFError) as e:
        raise DatasetError(f"{path}: corrupt .npy header ({e})") from None
    need = int(np.prod(shape, dtype=np.float64) * dtype.itemsize) if dtype.itemsize else 0
    if need > available:
        raise DatasetError(
            f"{path}: its header claims shape {tuple(shape)} ({need / 1e6:.3g} MB) but the file holds "
            f"{available / 1e6:.3g} MB: truncated or corrupt"
        )


def save_dataset(ds: Dataset, path: str | os.PathLike) -> Path:
    """Write atomically (temp file + rename) so an interrupted save never leaves half a file."""
    from cernet_cli.files import json_text, write_npz

    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"frame": FRAME, "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
    meta.update(ds.metadata)
    extras = {k: getattr(ds, k) for k in EXTRAS if getattr(ds, k) is not None}
    if ds.joint_names is not None:
        extras["joint_names"] = np.array(ds.joint_names, dtype=str)
    if ds.takes is not None:
        extras["takes"] = np.array(json_text(ds.takes, None))
    arrays = dict(
        trajectories=ds.trajectories.astype(np.float32),
        labels=np.array(ds.labels, dtype=str),
        dt=np.float64(ds.dt),
        metadata=np.array(json_text(meta, None)),
        **extras,
    )
    return write_npz(path, arrays)


def _read_npz(path: Path) -> Dataset:
    readers.check_archive(path, ".npz file", error=DatasetError)  # sizes from the zip directory
    try:
        z = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise DatasetError(f"{path}: not a readable .npz file ({e})") from None
    with z:
        missing = [k for k in ("trajectories", "labels") if k not in z.files]
        if missing:
            raise DatasetError(
                f"{path}: missing {' and '.join(missing)} (a cernet dataset has trajectories, labels, dt, metadata)"
            )
        try:
            for k in ("trajectories", "labels", "dt", "metadata", *EXTRAS, "joint_names", "takes"):
                if k in z.files:
                    _check_member(z, k, path)
            traj, labels = z["trajectories"], z["labels"]
            dt = _scalar_dt(z["dt"], path) if "dt" in z.files else DT
            meta_text = str(z["metadata"]) if "metadata" in z.files else "{}"
            takes_text = str(z["takes"]) if "takes" in z.files else None
            extras = {k: z[k] for k in (*EXTRAS, "joint_names") if k in z.files}
        except ValueError as e:  # object arrays refuse to load without pickle
            if "pickle" in str(e):
                raise DatasetError(f"{path}: holds pickled Python objects, which cernet never loads") from None
            raise DatasetError(f"{path}: truncated or corrupt array inside the .npz ({e})") from None
        except (zipfile.BadZipFile, OSError, EOFError) as e:
            raise DatasetError(f"{path}: truncated or corrupt .npz file ({e})") from None
    meta = readers.loads_json(meta_text, f"{path}: metadata", error=DatasetError)
    takes = None if takes_text is None else readers.loads_json(takes_text, f"{path}: takes", error=DatasetError)
    if labels.dtype.kind not in "US":
        raise DatasetError(f"{path}: labels must be strings, got dtype {labels.dtype}")
    if labels.ndim != 1:
        raise DatasetError(f"{path}: labels must be a 1-D list of strings, got shape {labels.shape}")
    names = extras.pop("joint_names", None)
    if names is not None and (names.dtype.kind not in "US" or names.ndim != 1):
        raise DatasetError(f"{path}: joint_names must be a 1-D list of strings, got {names.dtype} {names.shape}")
    try:
        return Dataset(
            traj,
            labels.tolist(),
            dt,
            meta if isinstance(meta, dict) else {},
            joint_names=None if names is None else names.tolist(),
            **extras,
            path=path,
            takes=takes,
        )
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


def _check_member(z, key: str, path: Path) -> None:
    """An .npz member whose header claims more than the member holds is refused before loading."""
    info = z.zip.getinfo(key + ".npy")
    with z.zip.open(info) as fh:
        check_npy_header(fh, path, info.file_size)


def _scalar_dt(v: np.ndarray, path: Path) -> float:
    if v.shape != () or v.dtype.kind not in "fiu":
        raise DatasetError(f"{path}: dt must be one number (seconds per step), got an array of shape {v.shape}")
    return float(v)


def import_raw_npy(
    path: str | os.PathLike, labels: list[str] | None = None, dt: float = DT, source: str | None = None
) -> Dataset:
    """The paper's raw (K, T, 3) float array (labels a-z in order unless given)."""
    path = regular_file(Path(path), "raw .npy file")
    with open(path, "rb") as fh:
        check_npy_header(fh, path, path.stat().st_size)
    try:
        a = np.load(path, allow_pickle=False)
    except ValueError as e:
        if "pickle" in str(e):
            raise DatasetError(f"{path}: holds pickled Python objects, which cernet never loads") from None
        raise DatasetError(f"{path}: truncated or corrupt .npy file ({e})") from None
    except (OSError, EOFError) as e:
        raise DatasetError(f"{path}: not a readable .npy file ({e})") from None
    if isinstance(a, np.lib.npyio.NpzFile):
        raise DatasetError(f"{path}: is an .npz archive; name it .npz")
    try:
        a = validate_trajectories(a)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None
    if labels is None:
        if a.shape[0] > len(LETTERS):
            raise DatasetError(
                f"{path}: {a.shape[0]} trajectories but no labels; pass labels (a raw .npy is read as letters a-z in order)"
            )
        labels = list(LETTERS[: a.shape[0]])
    return Dataset(a, labels, dt, {"source": source or str(path), "robot": "reachy2021", "frame": FRAME}, path=path)


def load_dataset(spec: str | os.PathLike | Dataset) -> Dataset:
    """``builtin`` (the project's own alphabet), a cernet ``.npz``, or a raw ``(K, T, 3)`` ``.npy``."""
    if isinstance(spec, Dataset):
        return spec
    if str(spec) == "builtin":
        from cernet_cli.data.alphabet import builtin_alphabet

        return builtin_alphabet()
    path = Path(spec)
    if not path.exists():
        raise DatasetError(f"{path}: no such file (use 'builtin' for the built-in alphabet)")
    regular_file(path, ".npz or .npy file")
    with open(path, "rb", opener=_nonblocking) as fh:
        magic = fh.read(6)
    if magic.startswith(b"PK"):
        return _read_npz(path)
    if magic == b"\x93NUMPY":
        return import_raw_npy(path)
    raise DatasetError(f"{path}: neither a cernet .npz dataset nor a raw .npy array")


def _nonblocking(path, flags):
    return os.open(path, flags | getattr(os, "O_NONBLOCK", 0))
