"""Memory fidelity: how close the network's regeneration of each training demonstration is to it,
measured against how far apart the demonstrations themselves are.

    ratio = median_i DTW(regenerated_i, demo_i) / median_i DTW(demo_i, nearest other demo of its class)

The denominator is leave-one-out (no held-out data needed): the spread a recogniser must tell
apart.  A take alone in its class (one take per class) is measured against the nearest take of
the other classes instead, and the result says so (``against``).  Ratio < 1: the memory
reproduces a take more closely than the nearest other take of its class does; recognition by
synthesis can be no better than its regenerations.  DTW is the paper's (``metrics.dtw.dtw_score``:
dtaidistance per axis, mean over axes, metres).  Pure functions of arrays, no model.

A yardstick comes with it where every class has several takes (``ratio_class_mean``): the ratio a
memory would score that regenerates, for every take, its class's mean take (the step-by-step
mean of the class's takes, the take itself among them).  A memory at or above it draws at best
each class's average way of writing it; below it, it draws the takes themselves.
"""

from __future__ import annotations

import numpy as np

from cernet_cli.metrics.dtw import dtw_score

AGAINST_CLASS = "the nearest other take of its class"
AGAINST_OTHERS = "the nearest take of the other classes (one take per class)"


def nearest_other_take(demos, labels) -> tuple[np.ndarray, np.ndarray]:
    """Per take i: DTW to the nearest other take of its class, or (alone in its class) to the
    nearest take of any other class; and whether it was its own class (bool).  ``demos`` (N, T, D)."""
    demos, labels = np.asarray(demos, dtype=np.double), list(labels)
    n = len(demos)
    if n != len(labels):
        raise ValueError(f"{len(labels)} labels for {n} takes")
    if n < 2:
        raise ValueError("the fidelity ratio needs at least two takes")
    D = np.full((n, n), np.inf)
    for i in range(n):
        for j in range(i + 1, n):
            D[i, j] = D[j, i] = dtw_score(demos[i], demos[j])
    lab = np.array(labels, dtype=object)
    same = lab[:, None] == lab[None, :]
    np.fill_diagonal(same, False)
    own = same.any(axis=1)
    d = np.where(own, np.where(same, D, np.inf).min(axis=1), np.where(~same, D, np.inf).min(axis=1))
    return d, own


def fidelity_ratio(regenerated, demos, labels) -> dict:
    """The fidelity ratio of ``regenerated`` (N, T, D), the model's regeneration of each take of
    ``demos`` (N, T', D) with that take's class vector; DTW in the demos' units (metres)."""
    regenerated, demos = np.asarray(regenerated, dtype=np.double), np.asarray(demos, dtype=np.double)
    if len(regenerated) != len(demos):
        raise ValueError(f"{len(regenerated)} regenerations for {len(demos)} takes")
    regen = np.array([dtw_score(g, y) for g, y in zip(regenerated, demos)])
    spread, own = nearest_other_take(demos, labels)
    num, den = float(np.median(regen)), float(np.median(spread))

    def ratio(median: float) -> float:
        return median / den if den > 0 else float("inf")

    class_mean = None
    if own.all():  # every take has others in its class: the class-mean memory's ratio
        lab = np.array(labels, dtype=object)
        means = {l: demos[lab == l].mean(axis=0) for l in set(labels)}
        class_mean = ratio(float(np.median([dtw_score(means[l], y) for l, y in zip(labels, demos)])))
    against = (
        AGAINST_CLASS
        if own.all()
        else AGAINST_OTHERS
        if not own.any()
        else (
            f"{AGAINST_CLASS} ({int(own.sum())} takes); {AGAINST_OTHERS.split(' (')[0]} for the "
            f"{int((~own).sum())} alone in their class"
        )
    )
    return {
        "ratio": ratio(num),
        "ratio_class_mean": class_mean,
        "regeneration_median": num,
        "spread_median": den,
        "against": against,
        "takes": int(len(demos)),
        "alone_in_class": int((~own).sum()),
        "regeneration": regen.tolist(),
        "spread": spread.tolist(),
    }
