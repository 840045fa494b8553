"""Figures of a recognition run: confusion matrix, confidence boxplot, accuracy vs fraction observed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cernet_cli.metrics.recognition import groups, ranks


# --- figures ----------------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_confusion(matrix, classes, path: Path, title: str = "Top-1 confusion") -> Path:
    plt = _plt()
    m = np.asarray(matrix)
    fig, ax = plt.subplots(figsize=(7, 6))
    im = ax.imshow(m, cmap="Blues")
    ax.set_xticks(range(len(classes)), classes, fontsize=7)
    ax.set_yticks(range(len(classes)), classes, fontsize=7)
    ax.set_xlabel("predicted (Top-1)")
    ax.set_ylabel("true class")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, shrink=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_mse_boxplot(mse, C, truth, path: Path, stats: dict | None = None) -> Path:
    """The past-reconstruction MSE of the three groups, as the paper's Fig. 5."""
    plt = _plt()
    g = groups(C, truth)
    data = [np.asarray(mse)[g == i] for i in range(3)]
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.boxplot([d if d.size else [np.nan] for d in data], showfliers=True)
    ax.set_xticks([1, 2, 3], [f"Top-1 correct\n(n={data[0].size})", f"Top-2 correct\n(n={data[1].size})",
                              f"incorrect\n(n={data[2].size})"])
    ax.set_ylabel("final past-reconstruction MSE")
    ax.set_yscale("log")
    if stats:
        t = stats.get("mann_whitney_u", {})
        lines = [f"{k}: p={v['p']:.2g}" for k, v in t.items() if v.get("p") is not None]
        ax.set_title("; ".join(lines), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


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
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def write_figures(out: Path, C_history, mse, truth, classes, stats: dict, dtw: dict | None = None) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return [plot_confusion(stats["confusion"]["matrix"], classes, out / "confusion.png"),
            plot_mse_boxplot(mse, C_history[:, -1], truth, out / "mse_boxplot.png", stats["confidence"]),
            plot_accuracy_curve(C_history, truth, out / "accuracy_vs_fraction.png", dtw)]
