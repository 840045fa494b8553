"""Statistics of a recognition run (paper Sec. 4.4, Fig. 5; the figures are in report/recognition_figures.py).

* Top-1 / Top-2 accuracy (Top-2: the true class is first or second),
* accuracy against the fraction of the trajectory observed (C after t steps),
* the confusion matrix (PNG),
* the final past-reconstruction MSE of three disjoint groups, as the paper: Top-1 correct,
  Top-2 correct (true class second), incorrect; two-sided Mann-Whitney U tests between them
  (``scipy.stats.mannwhitneyu``) and the boxplot (PNG, as Fig. 5),
* AUROC of the confidence signal (low MSE = confident) for Top-1 correct vs not, which is
  U / (n1 n2) of the same Mann-Whitney test.

Small samples: every test carries its group sizes ``n``, and ``enough`` is False when a group has
fewer than ``MIN_GROUP_N`` trials (``small_sample_notes`` says it in words); callers print such a
statistic as "n/a" or with that warning, never as a bare number.
"""

from __future__ import annotations

import numpy as np

FRACTIONS = (0.25, 0.5, 0.75, 1.0)


GROUPS = ("top1_correct", "top2_correct", "incorrect")
GROUP_NAMES = {
    "top1_correct": "Top-1 correct",
    "top2_correct": "Top-2 correct",
    "incorrect": "incorrect",
    "top1": "Top-1 correct",
    "top2": "Top-2 correct",
}
MIN_GROUP_N = 5  # fewer trials than this in a group: a Mann-Whitney p or an AUROC says little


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
        out["groups"][name] = {
            "n": int(v.size),
            "median": float(np.median(v)) if v.size else None,
            "mean": float(v.mean()) if v.size else None,
            "q1": float(np.percentile(v, 25)) if v.size else None,
            "q3": float(np.percentile(v, 75)) if v.size else None,
        }
    tests = {}
    for a, b in [(0, 1), (0, 2), (1, 2)]:
        va, vb = mse[g == a], mse[g == b]
        key = f"{GROUPS[a].replace('_correct', '')}_vs_{GROUPS[b].replace('_correct', '')}"
        n = [int(va.size), int(vb.size)]
        if va.size and vb.size:
            r = mannwhitneyu(va, vb, alternative="two-sided")
            tests[key] = {"U": float(r.statistic), "p": float(r.pvalue), "n": n, "enough": min(n) >= MIN_GROUP_N}
        else:
            tests[key] = {"U": None, "p": None, "n": n, "enough": False}
    out["mann_whitney_u"] = tests
    correct = g == 0
    # confidence = -MSE: AUROC that a correct trial is more confident than an incorrect one
    out["auroc_top1_correct"] = auroc(-mse[correct], -mse[~correct])
    out["auroc_n"] = [int(correct.sum()), int((~correct).sum())]
    out["auroc_enough"] = min(out["auroc_n"]) >= MIN_GROUP_N
    out["min_group_n"] = MIN_GROUP_N
    return out


def pair_label(key: str) -> str:
    """'top1_vs_incorrect' -> 'Top-1 correct vs incorrect'."""
    a, b = key.split("_vs_")
    return f"{GROUP_NAMES.get(a, a)} vs {GROUP_NAMES.get(b, b)}"


def small_sample_notes(conf: dict) -> list[str]:
    """Plain sentences for each statistic whose groups are below ``MIN_GROUP_N`` trials."""
    m = conf.get("min_group_n", MIN_GROUP_N)
    notes = []
    for key, t in conf.get("mann_whitney_u", {}).items():
        if not t.get("enough", min(t["n"]) >= m):
            notes.append(
                f"{pair_label(key)}: n = {t['n'][0]} and {t['n'][1]}, below {m} per group, "
                "so its Mann-Whitney p is not meaningful (n/a)."
            )
    n = conf.get("auroc_n")
    if n is not None and not conf.get("auroc_enough", min(n) >= m):
        notes.append(
            f"AUROC (Top-1 correct vs not): n = {n[0]} and {n[1]}, below {m} per group (n/a); "
            "more trials give it meaning (--letter-trials N, or more takes in the --from file)."
        )
    return notes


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
