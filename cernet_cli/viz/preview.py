"""A matplotlib still of an .rrd recording, read back with RrdReader (no viewer needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cernet_cli.viz.style import AXES, DISTURBED, FUTURE, OBSERVED, PAST, PREDICTED, TRUTH


# --- a still picture of a saved recording, for where no viewer runs ---------------------------
def _read_rrd(path):
    from rerun.chunk import RrdReader

    rows: dict[tuple[str, str], list] = {}
    static: dict[tuple[str, str], object] = {}
    for c in RrdReader(path).stream().to_chunks():
        rb = c.to_record_batch()
        names = rb.schema.names
        steps = rb.column("step").to_pylist() if "step" in names else None
        for n in names:
            if ":" not in n:
                continue
            vals = rb.column(n).to_pylist()
            if c.is_static:
                static[(c.entity_path, n)] = vals[-1]
            elif steps is not None:
                rows.setdefault((c.entity_path, n), []).extend((s, v) for s, v in zip(steps, vals) if v is not None)
    for k in rows:
        rows[k].sort(key=lambda r: r[0])
    return rows, static


def _arm_strips(path) -> list[np.ndarray]:
    """The arm's links at the last logged step, in the world frame: each link's segments (drawn in
    its own frame) carried through the joint transforms, as the viewer places them."""
    from rerun.chunk import RrdReader
    from scipy.spatial.transform import Rotation

    edges: dict[str, tuple] = {}  # child frame -> (step, parent, translation, quaternion)
    links: dict[str, tuple] = {}  # entity -> (frame, strips)
    for c in RrdReader(path).stream().to_chunks():
        rb = c.to_record_batch()
        names, n = rb.schema.names, rb.num_rows

        def col(k, rb=rb, names=names, n=n):
            return rb.column(k).to_pylist() if k in names else [None] * n

        if "Transform3D:child_frame" in names and "Transform3D:parent_frame" in names:
            steps = [-1] * n if c.is_static or "step" not in names else rb.column("step").to_pylist()
            for s, ch, pa, tr, q in zip(
                steps,
                col("Transform3D:child_frame"),
                col("Transform3D:parent_frame"),
                col("Transform3D:translation"),
                col("Transform3D:quaternion"),
            ):
                if ch and pa and (ch[0] not in edges or s >= edges[ch[0]][0]):
                    edges[ch[0]] = (s, pa[0], tr[0] if tr else [0, 0, 0], q[0] if q else [0, 0, 0, 1])
        if c.is_static and "CoordinateFrame:frame" in names and "LineStrips3D:strips" in names:
            links[c.entity_path] = (col("CoordinateFrame:frame")[-1][0], col("LineStrips3D:strips")[-1])
    out = []
    for frame, strips in links.values():
        pts = [np.asarray(st, dtype=float) for st in strips]
        f, seen = frame, set()
        while f in edges and f not in seen:  # up to the world frame (the root's parent)
            seen.add(f)
            _, f, tr, q = edges[f]
            pts = [Rotation.from_quat(q).apply(p) + np.asarray(tr, dtype=float) for p in pts]
        out += pts
    return out


class _Recording:
    """The logged rows of a saved recording, by (entity, component)."""

    def __init__(self, rrd):
        self.rows, self.static = _read_rrd(rrd)
        self.arm = _arm_strips(rrd)

    def series(self, entity, comp="Scalars:scalars"):
        r = self.rows.get((entity, comp), [])
        if not r:
            return np.array([]), np.empty((0, 0))
        w = max(len(v) for _, v in r)
        return (np.array([s for s, _ in r]), np.array([list(v) + [np.nan] * (w - len(v)) for _, v in r], dtype=float))

    def last(self, entity, comp):
        r = self.rows.get((entity, comp), [])
        return r[-1][1] if r else None

    def shade(self, ax):
        """The disturbance window, shaded."""
        sp, act = self.series("/perturb/active")
        if len(sp):
            for s in sp[act[:, 0] > 0.5]:
                ax.axvspan(s - 0.5, s + 0.5, color=np.array(DISTURBED) / 255, alpha=0.15, lw=0)


def _draw_3d(ax3, rec: _Recording):
    paths = rec.last("/world/paths", "LineStrips3D:strips") or []
    for strip, c, lab in zip(paths, (OBSERVED, PREDICTED), ("observed", "predicted")):
        p = np.array(strip)
        if len(p):
            ax3.plot(p[:, 0], p[:, 1], p[:, 2], color=np.array(c) / 255, lw=2, label=lab)
    for entity, c, lab, ls in (
        ("/world/truth", TRUTH, "training trajectory", "--"),
        ("/world/future", FUTURE, "future (current C)", "-"),
        ("/world/past", PAST, "past reconstruction", "-"),
    ):
        s = rec.last(entity, "LineStrips3D:strips")
        if s:
            p = np.array(s[0])
            ax3.plot(p[:, 0], p[:, 1], p[:, 2], ls, color=np.array(c) / 255, lw=1.2, label=lab)
    d = rec.last("/world/disturbed", "Points3D:positions")
    if d:
        d = np.array(d)
        ax3.scatter(d[:, 0], d[:, 1], d[:, 2], color=np.array(DISTURBED) / 255, s=14, label="disturbed")
    label = "arm (its URDF at the joints)"
    for a in rec.arm:
        if len(a) > 1 and np.linalg.norm(a[-1] - a[0]) > 1e-9:
            ax3.plot(a[:, 0], a[:, 1], a[:, 2], "-o", color="0.45", lw=4, ms=4, label=label)
            label = None
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title("arm and tip paths (3-D)")
    ax3.legend(loc="upper left", fontsize=7)
    ax3.set_box_aspect((1, 1, 1))
    try:
        ax3.set_aspect("equal")
    except Exception:
        pass


def _draw_tip(fig, gs, rec: _Recording):
    for i, a in enumerate(AXES):
        ax = fig.add_subplot(gs[i, 1])
        s, v = rec.series(f"/tip/{a}")
        if len(s):
            ax.plot(s, v[:, 0], color=np.array(OBSERVED) / 255, lw=1.2, label="observed")
            if v.shape[1] > 1:
                ax.plot(s, v[:, 1], color=np.array(PREDICTED) / 255, lw=1.2, label="predicted")
        rec.shade(ax)
        ax.set_ylabel(f"{a} (m)")
        if i == 0:
            ax.legend(loc="upper right", fontsize=7, ncol=2)
            ax.set_title("tip position: observed vs predicted (step timeline)")


def _draw_errors(ax, rec: _Recording):
    s, e = rec.series("/error/prediction")
    names = rec.static.get(("/error/prediction", "SeriesLines:names")) or []
    if len(s):
        for k in range(e.shape[1]):
            ax.semilogy(s, np.abs(e[:, k]) + 1e-12, lw=1, label=names[k] if k < len(names) else f"series {k}")
        ax.legend(fontsize=6, ncol=2, loc="upper right")
    rec.shade(ax)
    ax.set_xlabel("step")
    ax.set_title("prediction error per layer (disturbance shaded)", fontsize=9)


def _draw_class(axb, rec: _Recording):
    bar = rec.last("/class/vector", "BarChart:values")
    doc = rec.static.get(("/class/names", "TextDocument:text"))
    classes = [ln.split(": ", 1)[1] for ln in doc[0].splitlines()] if doc else None
    if bar:
        b = np.asarray(bar[0]["buffer"] if isinstance(bar[0], dict) and "buffer" in bar[0] else bar, dtype=float).ravel()
        axb.bar(range(len(b)), b, color=np.array(PAST) / 255)
        if classes and len(classes) == len(b):
            axb.set_xticks(range(len(b)), classes, fontsize=7)
    axb.set_title("class vector C (last step)", fontsize=9)


def preview(rrd, png, title: str | None = None) -> Path:
    """Render a saved recording as one matplotlib figure laid out like the default blueprint:
    the 3-D paths and the arm at the last step, x/y/z observed vs predicted, the per-layer errors
    with the disturbance window shaded, and the class vector at the end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = _Recording(rrd)
    fig = plt.figure(figsize=(15, 8.5))
    gs = fig.add_gridspec(4, 2, width_ratios=[1.1, 1.4], hspace=0.45, wspace=0.15)
    _draw_3d(fig.add_subplot(gs[:3, 0], projection="3d"), rec)
    _draw_tip(fig, gs, rec)
    _draw_errors(fig.add_subplot(gs[3, 1]), rec)
    _draw_class(fig.add_subplot(gs[3, 0]), rec)
    fig.suptitle(title or f"cernet live view: {Path(rrd).name}")
    from cernet_cli.files import write_figure

    try:
        return write_figure(png, fig, dpi=90, bbox_inches="tight")  # atomic: never half a PNG
    finally:
        plt.close(fig)
