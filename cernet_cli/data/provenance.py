"""The data a model was trained on: the one place every consumer finds it.

Training stores ``info["data"] = {source, builtin, path, sha256, n}`` (``training.parts.
data_identity``, both rules).  ``resolve(mem)`` finds those trajectories again, and only those:

* the built-in alphabet is recognised by its content (the stored sha256 is the built-in
  alphabet's, or that of the built-in letters the model has), never by the ``source`` text;
* a file is looked for at the stored ``path``, then under the same name in the model's own folder
  (a run folder moved with its data), and used only when its content hash is the stored one;
* the metadata ``source`` is a description ("cernet record --backend sim", "pbdlib:...", any text
  a user wrote): it is never resolved as a path.

Calibration and per-demonstration hypotheses (``inference.calibration.calibration_for``), the
DTW-1NN peer (``baselines.dtw_nn.training_templates``) and ``--truth auto``
(``data.truth.truth_for``) all go through here; when the data is gone or changed,
``resolve`` says why instead of guessing.  ``training_copies`` names the queries (``cernet infer
--from``, ``cernet evaluate --data``) that are the training takes again.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cernet_cli.data.dataset import Dataset, DatasetError, content_hash, load_dataset


@dataclass
class Provenance:
    """What ``resolve`` found: the dataset (None when not found) and why not."""

    dataset: Dataset | None
    reason: str | None = None  # why it is not available, for a message ("... is not on disk any more")
    where: str | None = None  # the file it was read from, or "builtin"
    stored_path: str | None = None  # the path training recorded, for the hint

    @property
    def found(self) -> bool:
        return self.dataset is not None


def _builtin(want: str | None, classes) -> Dataset | None:
    """The built-in alphabet, or the model's letters of it, when its content hash is ``want``."""
    from cernet_cli.data.alphabet import builtin_alphabet

    full = builtin_alphabet()
    if want is None:
        return None
    if content_hash(full) == want:
        return full
    if classes and all(c in full.classes for c in classes):
        sub = full.select(list(classes))
        if content_hash(sub) == want:
            return sub
    return None


def _candidates(mem, path: str) -> list[Path]:
    """The stored path, then the same file name in the model's folder (each once)."""
    out = [Path(path)]
    ckpt = (getattr(mem, "meta", None) or {}).get("path")
    if ckpt is not None:
        beside = Path(ckpt).parent / Path(path).name
        if beside.resolve() != Path(path).resolve():
            out.append(beside)
    return out


def resolve(mem) -> Provenance:
    """The model's own training data, found by content hash (see the module docstring)."""
    data = (getattr(mem, "meta", None) or {}).get("data") or {}
    want, path = data.get("sha256"), data.get("path")
    classes = list(getattr(mem, "classes", None) or [])
    if want is None:
        return Provenance(
            None,
            "the model stored no content hash of its training data (trained by an older "
            "cernet, or from data that was never a file)",
        )
    ds = _builtin(want, classes)
    if ds is not None:
        return Provenance(ds, where="builtin")
    if data.get("builtin"):
        return Provenance(None, "the built-in alphabet has changed since the model was trained on it (content hash differs)")
    if not path:
        return Provenance(None, "the model was trained on data that was never saved to a file (no path stored)")
    changed = None
    for p in _candidates(mem, str(path)):
        if not p.is_file():
            continue
        try:
            ds = load_dataset(p)
        except DatasetError as e:
            changed = f"its training data {p} cannot be read any more ({e})"
            continue
        if content_hash(ds) == want:
            return Provenance(ds, where=str(p), stored_path=str(path))
        changed = f"its training data {p} has changed since it was trained (content hash differs)"
    return Provenance(None, changed or f"its training data {path} is not on disk any more", stored_path=str(path))


def training_data(mem, hint: str = "pass --truth PATH (the training data) or --truth builtin") -> Dataset:
    """``resolve(mem).dataset``, or a DatasetError that says why and what to pass."""
    r = resolve(mem)
    if r.dataset is None:
        raise DatasetError(f"{(getattr(mem, 'meta', None) or {}).get('path', 'the model')}: {r.reason}; {hint}")
    return r.dataset


def check_classes(mem, ds: Dataset, what: str = "the calibration data") -> None:
    """A DatasetError unless ``ds`` holds exactly the model's classes."""
    have, want = set(ds.classes), set(mem.classes)
    if have == want:
        return
    missing = "".join(sorted(want - have)) if all(len(c) == 1 for c in want) else ", ".join(sorted(want - have))
    extra = "".join(sorted(have - want)) if all(len(c) == 1 for c in have) else ", ".join(sorted(have - want))
    parts = ([f"it lacks {missing[:40]!r}"] if missing else []) + (
        [f"{extra[:40]!r} {'is not a class' if len(have - want) == 1 else 'are not classes'} of the model"] if extra else []
    )
    raise DatasetError(f"{what} does not hold the model's classes ({', '.join(mem.classes)[:60]}): {'; '.join(parts)}")


# --- sittings: which recording (a file's first, or a resumed one) made each take -----------------------------------------------
def take_sittings(ds: Dataset, where: str | None = None) -> np.ndarray:
    """(K,) int: each take's sitting, ``ds.takes[k]["sitting"]`` (``cernet record``: 0 for a file's
    first recording, one more for each resumed one; LeRobot export and import carry it), 0 where a
    take has no record or no sitting (a file from before sittings: one sitting).  A sitting that is
    not a whole number >= 0 is a DatasetError naming the take (``where``: the file, for the message)."""
    out = np.zeros(len(ds), dtype=np.int64)
    for k, rec in enumerate(ds.takes or []):
        v = rec.get("sitting")
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            at = where or (str(ds.path) if ds.path is not None else "the dataset")
            raise DatasetError(
                f"{at}: take {k} has sitting {v!r}; a sitting is a whole number >= 0 (0: the file's first recording)"
            )
        out[k] = v
    return out


def next_sitting(ds: Dataset | None) -> int:
    """The sitting a resumed recording's takes get: 0 for a new file, else one more than its last."""
    return 0 if ds is None or not len(ds) else int(take_sittings(ds).max()) + 1


# --- queries that are the training takes again ---------------------------------------------------
COPY_FRACTION = 0.02  # a query within 2 % of the takes' size (bounding-box diagonal) of a training take at
# every step is one of them again: a recording replayed, or re-recorded with the same seed. The simulated
# person's takes of the built-in letters (seeds 0 and 1) are at their farthest step 8-36 % of that size away
# with variation "low" (median 15 %), 15-63 % with "human" (median 31 %): new takes; with "none", 0 %


@dataclass
class Copies:
    """Which queries are (near-)copies of the model's training takes (``training_copies``)."""

    of: list[int]  # per query: the index of the training take it copies, or -1
    tolerance_m: float  # the largest distance (m) at the farthest step that counted as a copy
    where: str | None = None  # the training data they were compared with

    @property
    def n(self) -> int:
        return sum(1 for i in self.of if i >= 0)

    def line(
        self,
        what: str = "queries",
        so: str = "recognising them measures the memory, not new takes; record new ones (cernet record with another --seed)",
    ) -> str | None:
        """One sentence for the user (``so``: what that means for the numbers), or None when no query is a copy."""
        if not self.n:
            return None
        every = self.n == len(self.of)
        return (
            f"{'all ' if every else ''}{self.n} of the {len(self.of)} {what} {'are' if self.n > 1 else 'is'} (near-)copies of the "
            f"model's training takes (within {self.tolerance_m * 1000:.1f} mm at every step of {self.where}): "
            f"{so}"
        )


def near_copies(queries: np.ndarray, takes: np.ndarray, fraction: float = COPY_FRACTION) -> tuple[np.ndarray, float]:
    """(per query, the index of the take it is within ``fraction`` of the takes' median size of at
    every step (after resampling to the takes' length), else -1; that tolerance in metres).
    queries (N, T', D), takes (M, T, D), metres."""
    q, x = np.asarray(queries, dtype=np.float64), np.asarray(takes, dtype=np.float64)
    if q.ndim != 3 or x.ndim != 3 or q.shape[2] != x.shape[2] or not len(q) or not len(x):
        return np.full(len(q), -1), 0.0
    T = x.shape[1]
    if q.shape[1] != T:  # a copy resampled to another length is still a copy
        s, src = np.linspace(0, q.shape[1] - 1, T), np.arange(q.shape[1])
        q = np.stack([np.stack([np.interp(s, src, a[:, d]) for d in range(a.shape[1])], -1) for a in q])
    size = float(np.median(np.linalg.norm(x.max(axis=1) - x.min(axis=1), axis=-1)))
    tol = fraction * size
    out = np.full(len(q), -1)
    for a in range(0, len(q), 32):  # (32, M, T) distances at a time
        far = np.linalg.norm(q[a : a + 32, None] - x[None], axis=-1).max(axis=-1)  # (32, M) the farthest step
        best = far.argmin(axis=1)
        hit = far[np.arange(len(best)), best] <= tol
        out[a : a + 32][hit] = best[hit]
    return out, tol


def training_copies(mem, queries: np.ndarray) -> Copies | None:
    """Which of ``queries`` (N, T, D) metres are (near-)copies of the model's own training takes
    (``near_copies``), found by ``resolve``; None when its training data cannot be found."""
    found = resolve(mem)
    if found.dataset is None:
        return None
    of, tol = near_copies(queries, found.dataset.trajectories)
    return Copies([int(i) for i in of], tol, found.where)


# the content hash (``data.format.content_hash``) of the paper's 26 letters, the authors' released
# reachy_alphabet_26x100x3.npy as `cernet data import` reads it: the data of the paper's Sec. 4.4 protocol
PAPER_LETTERS_SHA256 = "20fd1e83820d8afe53bc0444165557f6b1d9c53ce0469d39f73b1e64c9b87527"


def trained_on_paper_letters(mem) -> bool:
    """The model learnt the paper's 26 letters (by the stored content hash of its training data):
    where the paper's recognition numbers (Sec. 4.4) are a yardstick for its own."""
    data = (getattr(mem, "meta", None) or {}).get("data") or {}
    return data.get("sha256") == PAPER_LETTERS_SHA256 and len(getattr(mem, "classes", None) or []) == 26
