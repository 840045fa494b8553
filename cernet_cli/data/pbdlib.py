"""Import PbDlib's "2Dletters" handwriting (real human demonstrations) onto Reachy's table.

The folder holds ``A.mat`` .. ``Z.mat``; ``scipy.io.loadmat(f)['demos']`` is a (1, n) object
array and ``demos[0][i][0, 0]['pos']`` a (2, 200) array (one continuous pen stroke, arbitrary
units about [-10, 10], u right and v up).  Each demonstration becomes one (steps, 3) trajectory
labelled with the lowercase letter ('a' for A.mat), placed with the built-in alphabet's
convention (``alphabet.page_to_torso``: letter up = +x, letter right = -y, centred at
``alphabet.CENTRE``, pen on the table at z = -0.40 m), at one scale for every file
(``SCALE`` m per unit: letters 10-15 cm tall), so sizes and offsets between demonstrations stay
as the people wrote them.

With ``lifts=True`` (the default) the trajectory is framed like a Reachy recording and the
built-in letters: it starts hovering at ``alphabet.START``, comes down onto the first point
(``alphabet.APPROACH_S``), writes the demonstration with its own timing (the 200 samples
spread evenly over the writing time), lifts the pen ``alphabet.END_LIFT`` and holds still.
With ``lifts=False`` the demonstration is simply resampled to ``steps`` points, pen down.
K = classes x demonstrations, in file order, so ``Dataset.first_per_class()`` is the first
demonstration of every letter.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cernet_cli.constants import DT, FRAME, LETTERS, STEPS_PER_LETTER, TABLE_Z
from cernet_cli.data import alphabet as alphabet
from cernet_cli.data.dataset import Dataset, DatasetError

SCALE = 0.0085  # metres per PbDlib unit (letters span 10-19 units: 9-16 cm)


WRITE_S = 3.2  # seconds of writing per demonstration when framed with lifts


def _resample(p: np.ndarray, n: int) -> np.ndarray:
    """(m, d) samples taken evenly in time -> n samples evenly in time (linear)."""
    src = np.linspace(0.0, 1.0, len(p))
    dst = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(dst, src, p[:, k]) for k in range(p.shape[1])], axis=1)


def read_demos(path: Path) -> list[np.ndarray]:
    """The (200, 2) page-coordinate demonstrations of one PbDlib .mat file."""
    import scipy.io

    try:
        mat = scipy.io.loadmat(path)
    except Exception as e:  # scipy raises ValueError, MatReadError, OSError, ... on bad files
        raise DatasetError(f"{path}: not a readable MATLAB file ({type(e).__name__}: {e})") from None
    if "demos" not in mat:
        raise DatasetError(f"{path}: no 'demos' variable (a PbDlib 2Dletters file has demos[0][i]['pos'])")
    demos = mat["demos"]
    out = []
    try:
        for i in range(demos.shape[1]):
            pos = np.asarray(demos[0][i][0, 0]["pos"], dtype=np.float64)
            if pos.ndim != 2 or pos.shape[0] != 2 or pos.shape[1] < 2:
                raise DatasetError(f"{path}: demonstration {i} 'pos' has shape {pos.shape}, expected (2, N)")
            if not np.all(np.isfinite(pos)):
                raise DatasetError(f"{path}: demonstration {i} contains NaN or infinity")
            out.append(pos.T)
    except DatasetError:
        raise
    except (IndexError, KeyError, ValueError, TypeError) as e:
        raise DatasetError(f"{path}: 'demos' is not laid out like PbDlib 2Dletters ({e})") from None
    if not out:
        raise DatasetError(f"{path}: holds no demonstrations")
    return out


def place(uv: np.ndarray, steps: int = STEPS_PER_LETTER, dt: float = DT, lifts: bool = True, scale: float = SCALE) -> np.ndarray:
    """One (m, 2) demonstration (u right, v up, origin at its centre, ``scale`` metres per unit;
    its samples evenly spaced in time) -> a (steps, 3) trajectory on Reachy's table.  The PbDlib
    letters and the $1 gestures (``data/dollar.py``) are both placed here."""
    xy = alphabet.page_to_torso(uv * scale)
    if not lifts:
        return np.column_stack([_resample(xy, steps), np.full(steps, TABLE_Z)])
    src = np.linspace(0.0, 1.0, len(xy))

    def writing(tau):
        return np.column_stack([np.interp(tau, src, xy[:, 0]), np.interp(tau, src, xy[:, 1]), np.full(len(tau), TABLE_Z)])

    return alphabet.compose(writing, xy[0], xy[-1], WRITE_S, steps, dt)


def import_pbdlib(
    folder: str | os.PathLike, steps: int = STEPS_PER_LETTER, letters=None, lifts: bool = True, dt: float = DT
) -> Dataset:
    """Every demonstration of the PbDlib 2Dletters folder (``letters``, e.g. "abc": a subset)."""
    folder = Path(folder)
    if not folder.exists():
        raise DatasetError(f"{folder}: no such folder (expected PbDlib 2Dletters A.mat .. Z.mat)")
    if not folder.is_dir():
        raise DatasetError(f"{folder}: is a file; expected a folder of PbDlib 2Dletters A.mat .. Z.mat")
    if int(steps) < 10:
        raise DatasetError(f"steps must be at least 10, got {steps}")
    files = {p.stem.lower(): p for p in folder.iterdir() if p.suffix.lower() == ".mat" and len(p.stem) == 1}
    if letters is None:
        wanted = [c for c in LETTERS if c in files]
        if not wanted:
            raise DatasetError(f"{folder}: no PbDlib letter files (A.mat .. Z.mat) in this folder")
    else:
        wanted = [c.lower() for c in letters]
        bad = [c for c in wanted if c not in LETTERS]
        if bad:
            raise DatasetError(f"letters must be a-z, got {''.join(bad)!r}")
        missing = [c for c in wanted if c not in files]
        if missing:
            raise DatasetError(f"{folder}: no {', '.join(c.upper() + '.mat' for c in missing)}")
    trajs, labels = [], []
    for c in wanted:
        for uv in read_demos(files[c]):
            trajs.append(place(uv, int(steps), dt, lifts))
            labels.append(c)
    meta = {
        "source": f"pbdlib:2Dletters:{folder.name}",
        "robot": "reachy2021",
        "frame": FRAME,
        "table_z": TABLE_Z,
        "pbdlib_scale_m_per_unit": SCALE,
        "lifts": bool(lifts),
    }
    return Dataset(np.round(np.stack(trajs), 6), labels, dt, meta)
