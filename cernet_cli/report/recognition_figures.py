"""Figures of a recognition run: confusion matrix, confidence boxplot, accuracy vs fraction observed,
and (recognition by synthesis, whose output is p(class)) the reliability of that probability."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cernet_cli.metrics.recognition import MIN_GROUP_N, groups, pair_label, ranks


# --- figures ----------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_confusion(matrix, classes, path: Path, title: str = "Top-1 confusion") -> Path:
    plt = _plt()
    m = np.asarray(matrix)
    from matplotlib.ticker import MaxNLocator

    fig, ax = plt.subplots(figsize=(7, 6))
    top = max(int(m.max()), 1)
    im = ax.imshow(m, cmap="Blues", vmin=0, vmax=top)
    ax.set_xticks(range(len(classes)), classes, fontsize=7)
    ax.set_yticks(range(len(classes)), classes, fontsize=7)
    ax.set_xlabel("predicted (Top-1)")
    ax.set_ylabel("true class")
    ax.set_title(f"{title} ({int(m.sum())} trials; the diagonal is correct)")
    cb = fig.colorbar(im, ax=ax, shrink=0.8, label="trials")
    cb.locator = MaxNLocator(integer=True, nbins=min(top, 6))
    cb.update_ticks()
    fig.tight_layout()
    from cernet_cli.report.figures import save_figure

    return save_figure(fig, path, dpi=120)


# what the per-trial "MSE" is under each recognition method (figure labels follow the method)
CONFIDENCE_LABEL = {"past": "final past-reconstruction MSE", "synthesis": "final cost of the best hypothesis (per step)"}


def plot_mse_boxplot(mse, C, truth, path: Path, stats: dict | None = None, method: str = "past") -> Path:
    """The final reconstruction error of the three groups, as the paper's Fig. 5: the
    past-reconstruction MSE (past) or the winning hypothesis's cost per step (synthesis)."""
    plt = _plt()
    g = groups(C, truth)
    data = [np.asarray(mse)[g == i] for i in range(3)]
    fig, ax = plt.subplots(figsize=(5, 4))
    _groups_with_points(ax, data)
    ax.set_xticks(
        [1, 2, 3], [f"Top-1 correct\n(n={data[0].size})", f"Top-2 correct\n(n={data[1].size})", f"incorrect\n(n={data[2].size})"]
    )
    ax.set_ylabel(CONFIDENCE_LABEL.get(method, CONFIDENCE_LABEL["past"]))
    _log_axis_labelled(ax, np.concatenate(data))
    title = ("final MSE" if method == "past" else "final cost") + " by recognition outcome (Mann-Whitney U)"
    if stats:
        lines = [
            f"{pair_label(k)}: "
            + (
                f"p = {v['p']:.2g}"
                if v.get("enough") and v.get("p") is not None
                else f"n/a (n = {v['n'][0]}, {v['n'][1]}; needs {MIN_GROUP_N} each)"
            )
            for k, v in stats.get("mann_whitney_u", {}).items()
        ]
        title += "\n" + "\n".join(lines)
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    from cernet_cli.report.figures import save_figure

    return save_figure(fig, path, dpi=120)


def _groups_with_points(ax, data: list[np.ndarray]) -> None:
    """A box for every group of at least 5 trials; every trial drawn as a point on top (a box of
    one or two trials is a line, not a distribution); 'no trials' written where a group is empty."""
    big = [i for i, d in enumerate(data) if d.size >= 5]
    if big:
        ax.boxplot([data[i] for i in big], positions=[i + 1 for i in big], showfliers=False, widths=0.5)
    rng = np.random.default_rng(0)
    for i, d in enumerate(data):
        if d.size:
            ax.plot(i + 1 + rng.uniform(-0.12, 0.12, d.size), d, "o", color=f"C{i}", ms=4, alpha=0.6, zorder=3)
    ax.set_xlim(0.5, 3.5)
    for i, d in enumerate(data):
        if not d.size:
            ax.text(
                i + 1, 0.5, "no trials", transform=ax.get_xaxis_transform(), ha="center", va="center", color="0.5", fontsize=9
            )


def _log_axis_labelled(ax, values: np.ndarray) -> None:
    """Log y with a labelled tick at 1, 2 and 5 of every decade, so a range inside one decade
    (all values under 2e-3, say) still has numbers on its axis."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    v = values[np.isfinite(values) & (values > 0)]
    if not v.size:
        return
    ax.set_yscale("log")
    lo, hi = v.min(), v.max()
    if hi / lo < 3:  # pad a narrow range so at least two ticks fall inside
        mid = np.sqrt(lo * hi)
        lo, hi = min(lo, mid / 2), max(hi, mid * 2)
    ax.set_ylim(lo / 1.15, hi * 1.15)
    ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:.0e}".replace("e-0", "e-").replace("e+0", "e")))
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.grid(alpha=0.3, axis="y")


def plot_accuracy_curve(C_history, truth, path: Path, dtw: dict | None = None) -> Path:
    """Top-1/Top-2 accuracy against the fraction observed (every step); DTW NN points if given."""
    plt = _plt()
    T = C_history.shape[1]
    r = ranks(C_history)[:, :, :2]
    tr = np.asarray(truth)[:, None]
    top1 = (r[:, :, 0] == tr).mean(0)
    top2 = ((r[:, :, 0] == tr) | (r[:, :, 1] == tr)).mean(0)
    f = np.arange(1, T + 1) / T
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(f, top1, label="CERNet Top-1")
    ax.plot(f, top2, label="CERNet Top-2")
    if dtw:
        xs = sorted(dtw)
        ax.plot(xs, [dtw[x] for x in xs], "ko--", label="DTW NN Top-1")
    ax.set_xlabel("fraction of the trajectory observed")
    ax.set_ylabel("accuracy")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"recognition accuracy while the letter is drawn ({len(tr)} trials)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    from cernet_cli.report.figures import save_figure

    return save_figure(fig, path, dpi=120)


RELIABILITY_FRACTIONS = (0.25, 0.5, 1.0)


def plot_reliability(p_history, truth, path: Path, fractions=RELIABILITY_FRACTIONS) -> Path:
    """Reliability diagrams of p(top class) after each fraction observed: accuracy against
    confidence per bin (15 equal-width bins, dot area ~ trials), the diagonal, and each bin's
    consistency bar (the 5-95 % range a perfectly calibrated predictor would show there)."""
    from cernet_cli.metrics.calibration import ece, ece_consistency, reliability, top_confidence

    plt = _plt()
    p = np.asarray(p_history, dtype=float)
    T = p.shape[1]
    fig, axes = plt.subplots(1, len(fractions), figsize=(3.3 * len(fractions), 3.5), sharey=True)
    for ax, fr in zip(np.atleast_1d(axes), fractions):
        conf, correct = top_confidence(p[:, max(1, int(round(fr * T))) - 1], truth)
        rows = [b for b in reliability(conf, correct)["bins"] if b["n"]]
        x = np.array([b["confidence"] for b in rows])
        ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls=":")
        ax.vlines(
            x,
            [b["calibrated_lo"] for b in rows],
            [b["calibrated_hi"] for b in rows],
            color="0.75",
            lw=6,
            label="calibrated: 90 % range",
        )
        n = np.array([b["n"] for b in rows], dtype=float)
        ax.scatter(x, [b["accuracy"] for b in rows], s=12 + 200 * n / n.max(), color="C0", zorder=3, label="observed")
        c = ece_consistency(conf, correct)
        ax.set_title(
            f"{fr:.0%} observed: ECE {ece(conf, correct):.3f}\n(calibrated ~{c['ece_floor']:.3f}, p {c['ece_p']:.2f})", fontsize=9
        )
        ax.set_xlim(0, 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("confidence p(top class)")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("accuracy")
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="upper left", markerscale=0.5)
    fig.suptitle(f"reliability of p(class), {len(conf)} trials", fontsize=10)
    fig.tight_layout()
    from cernet_cli.report.figures import save_figure

    return save_figure(fig, path, dpi=120)


def captions(stats: dict, n_trials: int, method: str = "past") -> dict[str, str]:
    """What each figure of ``write_figures`` shows and what to look for, by file stem."""
    conf = stats.get("confidence", {})
    g = {k: v["n"] for k, v in conf.get("groups", {}).items()}
    few = [k for k, n in g.items() if n < MIN_GROUP_N]
    synthesis = method == "synthesis"
    read = "p(class) at the last step" if synthesis else "the class vector C at the last step"
    error = (
        "How closely the best regenerated hypothesis matched what was observed (its final cost per step, "
        "recognition by synthesis)"
        if synthesis
        else "How well the model could reconstruct the observed past (final past-reconstruction MSE)"
    )
    out = {
        "confusion": f"Which letter was recognised (column) for each letter drawn (row), over {n_trials} trials, "
        f"from {read}. A perfect recogniser fills only the diagonal; "
        "off-diagonal cells show which letters are confused with which (e.g. letters that share "
        "strokes).",
        "mse_boxplot": f"{error}, "
        "split by outcome: Top-1 correct, true class second (Top-2), incorrect; as the paper's Fig. 5. "
        "Every trial is a dot; a group of 5 or more also gets a box (median, quartiles). "
        f"If the {'cost' if synthesis else 'MSE'} works as a confidence signal, the correct group sits lowest. "
        f"Groups: n = {g.get('top1_correct', 0)}, {g.get('top2_correct', 0)}, {g.get('incorrect', 0)}"
        + (f"; a group under {MIN_GROUP_N} trials gives no meaningful test (n/a)." if few else "."),
        "accuracy_vs_fraction": "Top-1 and Top-2 accuracy against how much of the letter had been observed when "
        f"{'p(class)' if synthesis else 'C'} was read. Look for how early the curves rise: recognition is useful online when the "
        "letter is known before it is finished. The dashed points are the DTW nearest-neighbour "
        "peer on the same trials.",
    }
    if synthesis:  # p(class) is a probability only there
        out["reliability"] = (
            "Is p(class) a probability? For the trials whose top class had a given confidence (x), the "
            "share that were right (y), after 25 %, 50 % and all of the letter; a calibrated recogniser lies on the "
            "diagonal. Each grey bar is the range (90 %) that a perfectly calibrated recogniser would show in that bin "
            "with that many trials: a dot outside its bar is miscalibration, inside it is what so few trials allow "
            "(the title's ECE beside what calibrated confidences would score, and the chance of this ECE from them)."
        )
    return out


def write_figures(
    out: Path, C_history, mse, truth, classes, stats: dict, dtw: dict | None = None, method: str = "past"
) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return [
        plot_confusion(stats["confusion"]["matrix"], classes, out / "confusion.png"),
        plot_mse_boxplot(mse, C_history[:, -1], truth, out / "mse_boxplot.png", stats["confidence"], method),
        plot_accuracy_curve(C_history, truth, out / "accuracy_vs_fraction.png", dtw),
    ] + ([plot_reliability(C_history, truth, out / "reliability.png")] if method == "synthesis" else [])
