"""The one trajectory dataset in memory: ``Dataset`` (trajectories, labels, dt, metadata, the
optional per-step arrays and the optional per-take records), its checks and its content hash.

Reading and writing it (the ``.npz`` format, the raw ``.npy`` importer, ``load_dataset``) is
``data/dataset.py``, which re-exports these names; this module imports no loader, so a module that
makes a dataset (``data/alphabet.py``) and the loader that names it (``load_dataset("builtin")``)
do not import each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cernet_cli.constants import DT, MAX_STEPS


class DatasetError(ValueError):
    """A trajectory file that cannot be used; the message says why and what to do."""


@dataclass
class Dataset:
    trajectories: np.ndarray  # (K, T, 3) float32, metres
    labels: list[str]
    dt: float = DT
    metadata: dict = field(default_factory=dict)
    # optional per-step arrays (see the module docstring); None where not recorded
    joints: np.ndarray | None = None  # (K, T, J) float32, rad
    joint_names: list[str] | None = None  # (J,)
    commands: np.ndarray | None = None  # (K, T, 3) float32, m
    timestamps: np.ndarray | None = None  # (K, T) float64, s since each trajectory's first sample
    path: Path | None = field(default=None, compare=False)  # the file it was read from, if any
    # optional: one record per trajectory (who, when, ...): a dict of JSON scalars each; None where not kept
    takes: list[dict] | None = None

    def __post_init__(self):
        self.trajectories = validate_trajectories(self.trajectories)
        validate_extras(self)
        self.takes = validate_takes(self.takes, len(self.trajectories))
        self.labels = [str(l) for l in self.labels]
        if len(self.labels) != len(self.trajectories):
            raise DatasetError(f"{len(self.labels)} labels for {len(self.trajectories)} trajectories")
        if not all(self.labels):
            raise DatasetError("empty label")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise DatasetError(f"dt must be a positive number of seconds, got {self.dt}")

    # classes in first-appearance order; index of each trajectory's class
    @property
    def classes(self) -> list[str]:
        return list(dict.fromkeys(self.labels))

    @property
    def class_index(self) -> np.ndarray:
        idx = {c: i for i, c in enumerate(self.classes)}
        return np.array([idx[l] for l in self.labels], dtype=np.int64)

    def __len__(self):
        return len(self.trajectories)

    @property
    def steps(self) -> int:
        return self.trajectories.shape[1]

    def select(self, labels) -> "Dataset":
        """The trajectories whose label is in ``labels`` (unknown labels are an error)."""
        labels = list(labels)
        unknown = [l for l in labels if l not in set(self.labels)]
        if unknown:
            raise DatasetError(
                f"unknown class(es) {', '.join(unknown)}; the dataset has "
                f"{''.join(self.classes) if all(len(c) == 1 for c in self.classes) else self.classes}"
            )
        keep = [i for i, l in enumerate(self.labels) if l in set(labels)]
        return self.take(keep)

    def first_per_class(self) -> "Dataset":
        """One trajectory per class (the first demonstration of each)."""
        seen, keep = set(), []
        for i, l in enumerate(self.labels):
            if l not in seen:
                seen.add(l)
                keep.append(i)
        return self.take(keep)

    def take(self, keep) -> "Dataset":
        """The trajectories at indices ``keep``, with their optional per-step arrays."""
        keep = list(keep)
        part = {k: None if getattr(self, k) is None else getattr(self, k)[keep] for k in EXTRAS}
        return Dataset(
            self.trajectories[keep],
            [self.labels[i] for i in keep],
            self.dt,
            dict(self.metadata),
            joint_names=self.joint_names,
            **part,
            takes=None if self.takes is None else [dict(self.takes[i]) for i in keep],
        )


EXTRAS = ("joints", "commands", "timestamps")  # the optional (K, T, ...) arrays


def _finite_numbers(a, name: str, shape: tuple) -> np.ndarray:
    """``a`` as a float array of ``shape`` (None: any size there), finite."""
    a = np.asarray(a)
    if a.dtype.kind not in "fiu":
        raise DatasetError(f"{name} must be numbers, got dtype {a.dtype}")
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise DatasetError(f"{name} must have shape {want} (one per trajectory and step), got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise DatasetError(f"{name} contain NaN or infinity (first at trajectory {bad[0]}, step {bad[1]})")
    return a


def validate_extras(ds: "Dataset") -> None:
    """Check (and convert) the optional per-step arrays of ``ds`` against its trajectories."""
    K, T = ds.trajectories.shape[:2]
    if ds.joints is not None:
        ds.joints = _finite_numbers(ds.joints, "joints", (K, T, None)).astype(np.float32)
        names = [str(n) for n in (ds.joint_names if ds.joint_names is not None else [])]
        if len(names) != ds.joints.shape[2]:
            raise DatasetError(f"{ds.joints.shape[2]} joints but {len(names)} joint_names; name every joint")
        if not all(names) or len(set(names)) != len(names):
            raise DatasetError(f"joint_names must be unique and non-empty, got {names}")
        ds.joint_names = names
    elif ds.joint_names is not None:
        raise DatasetError("joint_names without joints")
    if ds.commands is not None:
        ds.commands = _finite_numbers(ds.commands, "commands", (K, T, 3)).astype(np.float32)
    if ds.timestamps is not None:
        ds.timestamps = _finite_numbers(ds.timestamps, "timestamps", (K, T)).astype(np.float64)
        if np.any(np.diff(ds.timestamps, axis=1) < 0):
            k = int(np.argwhere(np.diff(ds.timestamps, axis=1) < 0)[0, 0])
            raise DatasetError(f"timestamps go backwards in trajectory {k}")


def validate_takes(takes, n: int) -> list[dict] | None:
    """``takes`` (None, or one dict per trajectory whose keys are strings and whose values are
    strings, whole or finite numbers, booleans or null) as a list of plain dicts."""
    if takes is None:
        return None
    if not isinstance(takes, (list, tuple)):
        raise DatasetError(f"takes must be a list of one record per trajectory, got {type(takes).__name__}")
    if len(takes) != n:
        raise DatasetError(f"{len(takes)} take records for {n} trajectories")
    out = []
    for k, rec in enumerate(takes):
        if not isinstance(rec, dict):
            raise DatasetError(f"take record {k} must be an object of names and values, got {type(rec).__name__}")
        for key, v in rec.items():
            ok = v is None or isinstance(v, (str, bool, int)) or (isinstance(v, float) and np.isfinite(v))
            if not isinstance(key, str) or not ok:
                raise DatasetError(f"take record {k}: {key!r} must be a name with a string, number, boolean or null value")
        out.append(dict(rec))
    return out


def validate_trajectories(a) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype == object:
        raise DatasetError("trajectories are Python objects, not numbers")
    if not np.issubdtype(a.dtype, np.floating) and not np.issubdtype(a.dtype, np.integer):
        raise DatasetError(f"trajectories must be numbers, got dtype {a.dtype}")
    if a.ndim != 3 or a.shape[2] != 3:
        raise DatasetError(f"trajectories must have shape (K, T, 3) (K sequences of T xyz points), got {a.shape}")
    if a.shape[0] < 1 or a.shape[1] < 2:
        raise DatasetError(f"need at least one trajectory of at least 2 steps, got shape {a.shape}")
    if a.shape[1] > MAX_STEPS:
        raise DatasetError(
            f"trajectories of {a.shape[1]:,} steps; cernet trains and loads at most {MAX_STEPS:,} "
            "steps per trajectory (resample them)"
        )
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise DatasetError(f"trajectories contain NaN or infinity (first at trajectory {bad[0]}, step {bad[1]})")
    if np.abs(a).max() > 10:
        raise DatasetError(f"trajectories must be in metres; values up to {np.abs(a).max():.3g} look like another unit")
    return a.astype(np.float32)


def content_hash(ds: Dataset) -> str:
    """sha256 of the trajectories (float32, C order) and labels: what a model was trained on."""
    import hashlib

    h = hashlib.sha256(np.ascontiguousarray(ds.trajectories, dtype=np.float32).tobytes())
    h.update("\x00".join(ds.labels).encode())
    return h.hexdigest()
