"""Statistics and figures of a recognition run (paper Sec. 4.4, Fig. 5).

* Top-1 / Top-2 accuracy (Top-2: the true class is first or second),
* accuracy against the fraction of the trajectory observed (C after t steps),
* the confusion matrix (PNG),
* the final past-reconstruction MSE of three disjoint groups, as the paper: Top-1 correct,
  Top-2 correct (true class second), incorrect; two-sided Mann-Whitney U tests between them
  (``scipy.stats.mannwhitneyu``) and the boxplot (PNG, as Fig. 5),
* AUROC of the confidence signal (low MSE = confident) for Top-1 correct vs not, which is
  U / (n1 n2) of the same Mann-Whitney test.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

FRACTIONS = (0.25, 0.5, 0.75, 1.0)
GROUPS = ("top1_correct", "top2_correct", "incorrect")


def ranks(C: np.ndarray) -> np.ndarray:
    """(..., K) class vectors -> class indices by decreasing value."""
    return np.argsort(-np.asarray(C), axis=-1)


def accuracy(C: np.ndarray, truth: np.ndarray) -> dict:
    r = ranks(C)
    truth = np.asarray(truth)
    return {"top1": float(np.mean(r[:, 0] == truth)), "top2": float(np.mean((r[:, 0] == truth) | (r[:, 1] == truth)))}


def accuracy_vs_fraction(C_history: np.ndarray, truth: np.ndarray, fractions=FRACTIONS) -> list[dict]:
    """Accuracy of C after round(f*T) observed steps, for each fraction f."""
    T = C_history.shape[1]
    out = []
    for f in fractions:
        t = max(1, int(round(f * T))) - 1
        out.append({"fraction": float(f), "step": t + 1, **accuracy(C_history[:, t], truth)})
    return out


def confusion(pred: np.ndarray, truth: np.ndarray, n: int) -> np.ndarray:
    m = np.zeros((n, n), dtype=int)
    np.add.at(m, (np.asarray(truth), np.asarray(pred)), 1)
    return m


def groups(C: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """0 = Top-1 correct, 1 = Top-2 correct (true class second), 2 = incorrect."""
    r = ranks(C)
    g = np.full(len(truth), 2)
    g[r[:, 1] == truth] = 1
    g[r[:, 0] == truth] = 0
    return g


def auroc(score_pos: np.ndarray, score_neg: np.ndarray) -> float | None:
    """P(score of a positive > score of a negative) (ties count half), via the U statistic."""
    from scipy.stats import mannwhitneyu
    if len(score_pos) == 0 or len(score_neg) == 0:
        return None
    u = mannwhitneyu(score_pos, score_neg, alternative="two-sided").statistic
    return float(u / (len(score_pos) * len(score_neg)))


def confidence_stats(mse: np.ndarray, C: np.ndarray, truth: np.ndarray) -> dict:
    from scipy.stats import mannwhitneyu
    g = groups(C, truth)
    mse = np.asarray(mse, dtype=float)
    out = {"groups": {}}
    for i, name in enumerate(GROUPS):
        v = mse[g == i]
        out["groups"][name] = {"n": int(v.size), "median": float(np.median(v)) if v.size else None,
                               "mean": float(v.mean()) if v.size else None,
                               "q1": float(np.percentile(v, 25)) if v.size else None,
                               "q3": float(np.percentile(v, 75)) if v.size else None}
    tests = {}
    for a, b in [(0, 1), (0, 2), (1, 2)]:
        va, vb = mse[g == a], mse[g == b]
        key = f"{GROUPS[a].replace('_correct', '')}_vs_{GROUPS[b].replace('_correct', '')}"
        if va.size and vb.size:
            r = mannwhitneyu(va, vb, alternative="two-sided")
            tests[key] = {"U": float(r.statistic), "p": float(r.pvalue), "n": [int(va.size), int(vb.size)]}
        else:
            tests[key] = {"U": None, "p": None, "n": [int(va.size), int(vb.size)]}
    out["mann_whitney_u"] = tests
    correct = g == 0
    # confidence = -MSE: AUROC that a correct trial is more confident than an incorrect one
    out["auroc_top1_correct"] = auroc(-mse[correct], -mse[~correct])
    return out


def summarise(C_history: np.ndarray, mse: np.ndarray, truth: np.ndarray, classes: list[str]) -> dict:
    """All numbers of a run with known labels."""
    truth = np.asarray(truth)
    C = C_history[:, -1]
    r = ranks(C)
    return {
        "trials": int(len(truth)),
        **accuracy(C, truth),
        "accuracy_vs_fraction": accuracy_vs_fraction(C_history, truth),
        "confusion": {"classes": list(classes), "matrix": confusion(r[:, 0], truth, len(classes)).tolist()},
        "confidence": confidence_stats(mse, C, truth),
    }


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
