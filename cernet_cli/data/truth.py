"""The ground truth a model is scored against: its training letters (or a given dataset), by label.

``cernet generate`` and ``cernet perturb`` choose it with ``--truth`` (``auto``: the model's own
training data, found by ``data.provenance``; ``builtin``; or a dataset path)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cernet_cli.data.dataset import Dataset, DatasetError, load_dataset
from cernet_cli.data.provenance import training_data


def truth_for(mem, source: str | Path | Dataset | None = None) -> Dataset:
    """The first take of each class to score against: from ``source``, else (``None`` or ``auto``)
    the model's training data (found and checked by ``data.provenance.training_data``)."""
    if source is None or str(source) == "auto":
        ds = training_data(mem).first_per_class()
    else:
        ds = load_dataset(source).first_per_class()
    missing = [c for c in mem.classes if c not in ds.classes]
    if missing and len(missing) == len(mem.classes):
        raise DatasetError(f"the ground truth (--truth) has none of the model's classes ({''.join(mem.classes)[:30]})")
    return ds


def resample(r: np.ndarray, steps: int) -> np.ndarray:
    """(T, 3) -> (steps, 3), linear in time (unchanged when it already has ``steps``)."""
    r = np.asarray(r, dtype=np.float64)
    if len(r) == steps:
        return r
    t0, t1 = np.linspace(0, 1, len(r)), np.linspace(0, 1, steps)
    return np.stack([np.interp(t1, t0, r[:, d]) for d in range(r.shape[1])], axis=1)


def truth_array(truth: Dataset, labels, steps: int) -> np.ndarray:
    """(len(labels), steps, 3): each label's path in ``truth``, resampled to ``steps``."""
    out = []
    for l in labels:
        if l not in truth.classes:
            raise DatasetError(f"the ground truth has no class {l!r}")
        out.append(resample(truth.trajectories[truth.classes.index(l)], steps))
    return np.stack(out) if out else np.zeros((0, steps, 3))
