"""Pictures of letter trajectories (matplotlib, Agg backend), and the helpers to read them.

Letters lie on the table in the robot's base frame.  :func:`to_page_xy` turns them into page
coordinates (u right, v up) so a person reads them upright: seen from above, from behind the
robot, the letter's up is the robot's forward (+x) and its right is the robot's right (-y).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

PEN_TOL = 0.012      # metres above the table that still count as pen-down (the Reachy pen is
                     # compliant: its contact height wanders by ~1 cm within one letter)


def to_page_xy(traj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) torso-frame points -> (u, v) page coordinates in metres: u = -y, v = x."""
    traj = np.asarray(traj)
    return -traj[..., 1], traj[..., 0]


def table_height(trajectories: np.ndarray) -> np.ndarray:
    """Per-trajectory table height (K,): the 5th percentile of z, capped near the dataset's."""
    z = np.asarray(trajectories)[..., 2]
    if z.ndim == 1:
        z = z[None]
    per = np.percentile(z, 5, axis=1)
    return np.minimum(per, np.percentile(z, 5) + 0.02)   # a letter never touching stays pen-up


def pen_down(trajectories: np.ndarray, tol: float = PEN_TOL) -> np.ndarray:
    """Boolean (K, T) (or (T,) for one trajectory): the pen is on the table."""
    a = np.asarray(trajectories)
    one = a.ndim == 2
    a = a[None] if one else a
    m = a[..., 2] <= table_height(a)[:, None] + tol
    return m[0] if one else m


def _draw(ax, traj, color, down_lw, alpha=1.0, start=True):
    u, v = to_page_xy(traj)
    down = pen_down(traj)
    ax.plot(u, v, color=color, lw=0.6, alpha=0.25 * alpha)                # pen-up, faint
    ax.plot(np.where(down, u, np.nan), v, color=color, lw=down_lw, alpha=alpha,     # pen-down, bold
            solid_capstyle="round")
    if start:
        ax.plot(u[0], v[0], "o", color=color, ms=2.5, alpha=alpha)


def plot_letters(ds, path: str | os.PathLike, title: str | None = None, overlay=None,
                 labels=("data", "overlay")) -> Path:
    """A grid with one panel per class holding every trajectory of that class (top view, upright).

    Pen-down parts are bold, pen-up parts faint, a dot marks the start.  ``overlay`` (a second
    Dataset, matched by label) is drawn on the same axes in another colour, e.g. generated vs
    training.  All panels share one scale, so sizes and placement compare across letters.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    classes = ds.classes + [c for c in (overlay.classes if overlay is not None else []) if c not in ds.classes]
    n = len(classes)
    cols = min(n, 7 if n <= 28 else 10)
    rows = int(np.ceil(n / cols))
    everything = [ds.trajectories] + ([overlay.trajectories] if overlay is not None else [])
    u, v = to_page_xy(np.concatenate([a.reshape(-1, 3) for a in everything]))
    pad = 0.01
    span = max(np.ptp(u), np.ptp(v)) / 2 + pad
    cu, cv = (u.min() + u.max()) / 2, (v.min() + v.max()) / 2

    fig, axes = plt.subplots(rows, cols, figsize=(1.7 * cols, 1.8 * rows + (0.4 if title else 0)),
                             squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    for ax, c in zip(axes.flat, classes):
        for j, i in enumerate(np.where(np.array(ds.labels) == c)[0]):
            _draw(ax, ds.trajectories[i], "C0", 2.0 if j == 0 else 0.8, 1.0 if j == 0 else 0.5, j == 0)
        if overlay is not None:
            for i in np.where(np.array(overlay.labels) == c)[0]:
                _draw(ax, overlay.trajectories[i], "C1", 1.4, 0.9)
        ax.set_xlim(cu - span, cu + span)
        ax.set_ylim(cv - span, cv + span)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(c, fontsize=11)
    if overlay is not None:
        from matplotlib.lines import Line2D
        fig.legend([Line2D([], [], color="C0", lw=2), Line2D([], [], color="C1", lw=2)], list(labels),
                   loc="lower right", fontsize=9, frameon=False)
    if title:
        fig.suptitle(title, fontsize=12)
    fig.text(0.01, 0.005, f"top view, {2 * span * 100:.0f} cm per panel; bold = pen on the table, "
                          "faint = pen up, dot = start", fontsize=7, color="0.4")
    fig.tight_layout(rect=(0, 0.02, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
