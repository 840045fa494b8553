"""The reference a model is scored against: its training letters (or a given dataset), by label."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cernet_cli.data.dataset import Dataset, DatasetError, load_dataset


# --- references and scores ------------------------------------------------------------------
def training_data(mem) -> Dataset:
    """The model's own training data, found by the path and checked by the content hash it
    stored (``data.provenance``); gone or changed is an error that says so, never a silent
    fallback: only a model trained on the built-in alphabet gets the built-in alphabet."""
    from cernet_cli.data.provenance import training_data as found

    return found(mem)


def reference_for(mem, reference: str | Path | Dataset | None = None) -> Dataset:
    """The training trajectories to compare with: ``reference``, else the model's training data
    (found and checked by ``training_data``)."""
    if reference is None or str(reference) == "auto":
        ds = training_data(mem).first_per_class()
    else:
        ds = load_dataset(reference).first_per_class()
    missing = [c for c in mem.classes if c not in ds.classes]
    if missing and len(missing) == len(mem.classes):
        raise DatasetError(f"the reference has none of the model's classes ({''.join(mem.classes)[:30]})")
    return ds


def resample(r: np.ndarray, steps: int) -> np.ndarray:
    """(T, 3) -> (steps, 3), linear in time (unchanged when it already has ``steps``)."""
    r = np.asarray(r, dtype=np.float64)
    if len(r) == steps:
        return r
    t0, t1 = np.linspace(0, 1, len(r)), np.linspace(0, 1, steps)
    return np.stack([np.interp(t1, t0, r[:, d]) for d in range(r.shape[1])], axis=1)


def reference_array(ref: Dataset, labels, steps: int) -> np.ndarray:
    out = []
    for l in labels:
        if l not in ref.classes:
            raise DatasetError(f"the reference has no class {l!r}")
        out.append(resample(ref.trajectories[ref.classes.index(l)], steps))
    return np.stack(out) if out else np.zeros((0, steps, 3))
