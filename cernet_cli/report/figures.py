"""Matplotlib figures of trajectories: letters on the page (top view), generated beside training
letters, training losses, a perturbation and its recovery.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from cernet_cli.metrics.recovery import Perturbation
    from cernet_cli.training.runs import Run
import os


# --- figures --------------------------------------------------------------------------------
def save_figure(fig, path, dpi: int = 110, **kw) -> Path:
    """Write ``fig`` atomically (a full disk leaves the previous file or none, never a 0-byte or
    half PNG) and close it."""
    from cernet_cli.files import write_figure

    path = Path(path)
    try:
        write_figure(path, fig, dpi=dpi, **kw)
    finally:
        _plt().close(fig)
    return path


PANEL = 0.20  # m: a letter panel is at least this wide, so figures of the same letters share a scale


def panel_frame(points: np.ndarray) -> tuple[float, float, float]:
    """(u centre, v centre, half-width) in page metres of panels holding ``points`` (..., 3):
    ``PANEL`` wide, or wider (1 cm margin) when the points need it."""
    u, v = to_page_xy(np.asarray(points).reshape(-1, 3))
    span = max(max(np.ptp(u), np.ptp(v)) / 2 + 0.01, PANEL / 2)
    return (u.min() + u.max()) / 2, (v.min() + v.max()) / 2, span


def _leaves(trajs: np.ndarray, cu: float, cv: float, span: float) -> bool:
    u, v = to_page_xy(np.asarray(trajs))
    return bool(np.nanmax(np.abs(u - cu)) > span or np.nanmax(np.abs(v - cv)) > span)


def footer(fig, text: str, fontsize: float = 7) -> float:
    """Write ``text`` at the bottom of ``fig``, wrapped to its width; returns the figure fraction it
    takes (for ``tight_layout(rect=(0, that, 1, 1))``)."""
    import textwrap

    width = max(20, int(fig.get_figwidth() * 72 / (0.55 * fontsize)))  # characters per line
    lines = textwrap.wrap(text, width)
    fig.text(0.01, 0.005, "\n".join(lines), fontsize=fontsize, color="0.4", va="bottom")
    return (len(lines) * fontsize * 1.3 / 72 + 0.04) / fig.get_figheight()


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_path(ax, traj, color, lw, label=None, alpha=1.0):
    u, v = to_page_xy(traj)
    down = pen_down(traj)
    ax.plot(u, v, color=color, lw=0.6, alpha=0.3 * alpha)
    ax.plot(np.where(down, u, np.nan), v, color=color, lw=lw, alpha=alpha, label=label, solid_capstyle="round")
    ax.plot(u[0], v[0], "o", color=color, ms=2.5, alpha=alpha)


def letters_figure(rows: dict[str, np.ndarray], truth: np.ndarray, letters: str, path: Path, title: str = "") -> Path:
    """A grid: one row per preset (``rows`` = {label: (L, T, 3) generated}), one column per letter,
    training letter in blue, generated in orange; top view, upright, one scale for every panel."""
    plt = _plt()
    cu, cv, span = panel_frame(truth)  # the training letters set the scale, as `data show`
    cut = any(_leaves(g, cu, cv, span) for g in rows.values())
    R, L = len(rows), len(letters)
    fig, axes = plt.subplots(R, L, figsize=(1.6 * L + 0.6, 1.6 * R + 0.5), squeeze=False)
    for i, (name, gen) in enumerate(rows.items()):
        for j, letter in enumerate(letters):
            ax = axes[i, j]
            _draw_path(ax, truth[j], "C0", 1.8, "training" if (i, j) == (0, 0) else None)
            _draw_path(ax, gen[j], "C1", 1.2, "generated" if (i, j) == (0, 0) else None, 0.9)
            ax.set_xlim(cu - span, cu + span)
            ax.set_ylim(cv - span, cv + span)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(letter, fontsize=11)
            if j == 0:
                ax.set_ylabel(name, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=11)
    foot = footer(
        fig,
        f"top view, {2 * span * 100:.0f} cm per panel; bold = pen down, faint = pen up, "
        "dot = start" + ("; a generated path leaving a panel is cut at its edge" if cut else ""),
    )
    fig.legend(loc="lower right", bbox_to_anchor=(1, foot), fontsize=8, frameon=False, ncol=2)  # above the footer
    fig.tight_layout(rect=(0, foot + 0.3 / fig.get_figheight(), 1, 1))
    return save_figure(fig, path)


def loss_figure(runs: list[Run], path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, r in enumerate(runs):
        n = min(len(h) for h in r.histories)
        if n == 0:
            continue
        H = np.stack([h[:n] for h in r.histories])
        ep = np.arange(1, n + 1)
        ax.plot(ep, H.mean(0), color=f"C{i}", lw=1.2, label=f"{r.preset} {r.name}", ls="-" if r.is_multi else "--")
        ax.fill_between(ep, H.min(0), H.max(0), color=f"C{i}", alpha=0.15, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("training loss (Eq. 7, mean per step)")
    ax.set_title("loss curves: mean over seeds, band = min..max")
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return save_figure(fig, path)


def perturbation_figure(
    clean, pert, truth: np.ndarray, p: Perturbation, path: Path, title: str = "", others: dict | None = None
) -> Path:
    """Layer errors |e^n| over time (disturbance shaded) and the path, for one letter.

    ``clean``/``pert``: ``experiments.generate.Generation`` of one letter, unperturbed and perturbed.
    ``others``: {label: (clean, pert)} of further models, drawn in the path panel.
    """
    from cernet_cli.report.figures import to_page_xy

    plt = _plt()
    fig, (a0, a1, a2) = plt.subplots(1, 3, figsize=(14, 4.3), gridspec_kw={"width_ratios": [1.3, 1.3, 1.1]})
    T, N = pert.layer_error.shape[1:3]
    t = np.arange(T)
    for n in range(N):
        name = f"layer {n} (%s)" if N > 1 else "%s"
        a0.plot(t, pert.layer_error[0, :, n], color=f"C{n}", label=name % "perturbed")
        a0.plot(t, clean.layer_error[0, :, n], color=f"C{n}", ls=":", lw=0.9, zorder=3, label=name % "clean")
    a0.set_yscale("log")
    a0.set_xlabel("step")
    a0.set_ylabel("|e^n| (posterior correction)")
    a0.set_title(f"{'layer errors' if N > 1 else 'the one layer: error'} (solid: perturbed, dotted: clean)", fontsize=10)
    a0.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)
    dev = np.linalg.norm(pert.observed[0] - clean.observed[0], axis=-1)
    a1.plot(t, 100 * dev, color="C3", label="|perturbed - clean| measured")
    eps = np.linalg.norm(pert.eps[0], axis=-1)
    a1b = a1.twinx()
    a1b.plot(t, eps, color="0.4", lw=0.9, label="|eps| prediction error (scaled units, right axis)")
    a1b.set_ylabel("|eps|", color="0.4")
    a1.set_xlabel("step")
    a1.set_ylabel("deviation (cm)")
    a1.set_title("deviation from the clean run", fontsize=10)
    h1, l1 = a1.get_legend_handles_labels()
    h2, l2 = a1b.get_legend_handles_labels()
    a1.legend(h1 + h2, l1 + l2, fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False)
    for ax in (a0, a1):
        ax.axvspan(p.start, p.end + 1, color="0.6", alpha=0.3, lw=0)
        ax.grid(alpha=0.3)
    # the perturbed path rejoins the clean one after the disturbance: drawn wide and pale first, the
    # clean one thin and dashed on top, so both stay visible where they coincide
    for label, traj, c, kw in [
        ("training", truth, "C0", {"lw": 1.4, "zorder": 2}),
        ("perturbed", pert.observed[0], "C3", {"lw": 3.2, "alpha": 0.45, "zorder": 3}),
        ("clean (on top)", clean.observed[0], "C2", {"lw": 1.1, "ls": "--", "zorder": 5}),
    ]:
        u, v = to_page_xy(traj)
        a2.plot(u, v, color=c, label=label, **kw)
    for i, (label, (_, op)) in enumerate((others or {}).items()):
        u, v = to_page_xy(op.observed[0])
        a2.plot(u, v, color=f"C{4 + i}", lw=0.9, ls="--", label=f"{label} perturbed")
    u, v = to_page_xy(pert.observed[0])
    a2.plot(
        u[p.start : p.end + 1],
        v[p.start : p.end + 1],
        color="k",
        lw=3,
        alpha=0.5,
        zorder=4,
        label=f"perturbed, steps {p.start}-{p.end}",
    )
    a2.set_aspect("equal", adjustable="datalim")
    a2.set_title("path (top view)")
    a2.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.04), frameon=False)
    a2.set_xticks([])
    a2.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


PEN_TOL = 0.012  # metres above the table that still count as pen-down (the Reachy pen is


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
    return np.minimum(per, np.percentile(z, 5) + 0.02)  # a letter never touching stays pen-up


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
    ax.plot(u, v, color=color, lw=0.6, alpha=0.25 * alpha)  # pen-up, faint
    ax.plot(
        np.where(down, u, np.nan),
        v,
        color=color,
        lw=down_lw,
        alpha=alpha,  # pen-down, bold
        solid_capstyle="round",
    )
    if start:
        ax.plot(u[0], v[0], "o", color=color, ms=2.5, alpha=alpha)


def plot_letters(ds, path: str | os.PathLike, title: str | None = None, overlay=None, labels=("data", "overlay")) -> Path:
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
    cu, cv, span = panel_frame(np.concatenate([a.reshape(-1, 3) for a in everything]))

    fig, axes = plt.subplots(rows, cols, figsize=(1.7 * cols, 1.8 * rows + (0.4 if title else 0)), squeeze=False)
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

        fig.legend(
            [Line2D([], [], color="C0", lw=2), Line2D([], [], color="C1", lw=2)],
            list(labels),
            loc="lower right",
            fontsize=9,
            frameon=False,
            ncol=2,
        )
    if title:
        fig.suptitle(title, fontsize=12)
    foot = footer(fig, f"top view, {2 * span * 100:.0f} cm per panel; bold = pen on the table, faint = pen up, dot = start")
    if overlay is not None:  # room for the legend row
        foot += 0.3 / fig.get_figheight()
    fig.tight_layout(rect=(0, foot, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_figure(fig, path)
