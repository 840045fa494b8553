"""DTW as the paper computes it: dtaidistance's ``dtw.distance`` per axis, in metres."""

from __future__ import annotations

import numpy as np


# --- DTW, the paper's convention ------------------------------------------------------------
def dtw_score(generated, truth) -> float:
    """Mean over the 3 axes of dtaidistance ``dtw.distance`` (metres) between two (T, 3) paths."""
    from dtaidistance import dtw

    g = np.ascontiguousarray(generated, dtype=np.double)
    r = np.ascontiguousarray(truth, dtype=np.double)
    if g.ndim != 2 or r.ndim != 2 or g.shape[1] != r.shape[1]:
        raise ValueError(f"dtw_score needs two (T, D) arrays with the same D, got {g.shape} and {r.shape}")
    return float(
        np.mean(
            [dtw.distance(np.ascontiguousarray(g[:, d]), np.ascontiguousarray(r[:, d]), use_c=True) for d in range(g.shape[1])]
        )
    )


def dtw_per_axis(generated, truth) -> np.ndarray:
    from dtaidistance import dtw

    g, r = np.asarray(generated, np.double), np.asarray(truth, np.double)
    return np.array(
        [dtw.distance(np.ascontiguousarray(g[:, d]), np.ascontiguousarray(r[:, d]), use_c=True) for d in range(g.shape[1])]
    )


def dtw_table(generated: np.ndarray, truth: np.ndarray, labels) -> dict:
    per = {l: dtw_score(g, r) for l, g, r in zip(labels, generated, truth)}
    v = np.array(list(per.values()))
    return {"per_letter": per, "mean": float(v.mean()) if len(v) else None, "sd": float(v.std()) if len(v) else None}


# --- DTW ------------------------------------------------------------------------------------
def dtw_matrix(generated: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(K, 3) paper DTW of each letter and axis (``dtw_per_axis`` of each), metres."""
    generated, truth = np.asarray(generated), np.asarray(truth)
    if generated.shape[0] != truth.shape[0]:
        raise ValueError(f"{generated.shape[0]} generated letters for {truth.shape[0]} ground-truth letters")
    return np.stack([dtw_per_axis(g, r) for g, r in zip(generated, truth)])


# --- reading generated letters --------------------------------------------------------------
def nearest_letters(generated, truth, labels) -> tuple[list[str], np.ndarray]:
    """The DTW nearest neighbour (``dtw_score``, the paper's per-axis DTW) of each generated path.

    ``generated`` (B, T, 3), ``truth`` (K, T', 3) with ``labels`` (K,): e.g. the training
    letters. Returns the label of each path's nearest ground truth and the (B, K) distances (metres).
    """
    generated, truth, labels = np.asarray(generated), np.asarray(truth), list(labels)
    if len(labels) != len(truth):
        raise ValueError(f"{len(labels)} labels for {len(truth)} ground-truth paths")
    D = np.array([[dtw_score(g, r) for r in truth] for g in generated]).reshape(len(generated), len(truth))
    return [labels[int(i)] for i in D.argmin(axis=1)], D


# --- how far a person's takes are out of step ---------------------------------------------------
def takes_out_of_step(trajectories: np.ndarray, labels, fraction: float = 0.25, max_takes: int = 8) -> dict | None:
    """How far two takes of a class are out of step at ``fraction`` of a take: on the DTW warping
    path between them (dtaidistance, positions), the steps j of one matched with step n of the
    other, mean |j - n| per pair, both orders read off one path (a warping path is its reverse's
    transposed); the median and 90th percentile over every pair of takes of a class (its first
    ``max_takes``), in steps and over n. None when no class has two takes."""
    from dtaidistance import dtw_ndim

    x = np.asarray(trajectories, dtype=np.double)
    lab = np.asarray(list(labels))
    n = max(2, int(round(fraction * x.shape[1])))
    dev = []
    for c in dict.fromkeys(lab.tolist()):
        idx = np.flatnonzero(lab == c)[:max_takes]
        for k, i in enumerate(idx):
            for j in idx[k + 1 :]:
                path = dtw_ndim.warping_path(np.ascontiguousarray(x[i]), np.ascontiguousarray(x[j]), use_c=True)
                dev.append(np.mean([abs(b - (n - 1)) for a, b in path if a == n - 1]))  # step n of i
                dev.append(np.mean([abs(a - (n - 1)) for a, b in path if b == n - 1]))  # step n of j
    if not dev:
        return None
    med = float(np.median(dev))
    p90 = float(np.percentile(dev, 90))
    return {"fraction": float(fraction), "step": n, "median": med, "p90": p90, "median_of_n": med / n, "pairs": len(dev)}
