"""Calibration of a classifier's confidence: AUROC, ECE, Brier, risk-coverage, selective accuracy.

Inputs are class probabilities ``p`` (N, K) and true class indices ``y`` (N,); the confidence of
a prediction is its top probability, ``correct`` whether the top class is the true one.

* ``auroc(conf, correct)``: P(conf of a correct > conf of a wrong prediction), ties half
  (the Mann-Whitney U statistic over n1 n2); None when one group is empty.
* ``ece(conf, correct, bins=15)``: expected calibration error, equal-width bins over [0, 1]
  (a confidence of exactly 1 goes in the last bin): sum_b (n_b / N) |acc_b - conf_b|.
* ``ece_consistency(conf, correct)``: the ECE these same confidences would show if they were
  perfectly calibrated (consistency resampling, Broecker & Smith 2007: each outcome drawn as
  Bernoulli(conf), ``draws`` times): its median (``ece_floor``: a finite set's ECE is biased
  upwards, so a calibrated predictor does not score 0) and the share of draws at or above the
  observed ECE (``ece_p``: small when the miscalibration is more than the sampling noise).
* ``brier(p, y)``: mean over trials of sum_k (p_k - [k == y])^2 (0 best, 2 worst).
* ``risk_coverage(conf, correct)``: trials sorted by decreasing confidence; at coverage i/N the
  risk is the error rate of the i most confident; ``aurc`` is the mean of the risks over
  i = 1..N (the area under that step curve).
* ``selective_accuracy(conf, correct, coverage=0.5)``: accuracy of the ceil(coverage N) most
  confident trials.
"""

from __future__ import annotations

import math

import numpy as np


def top_confidence(p: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(p, dtype=float)
    return p.max(axis=-1), p.argmax(axis=-1) == np.asarray(y)


def auroc(conf, correct) -> float | None:
    conf, correct = np.asarray(conf, float), np.asarray(correct, bool)
    pos, neg = conf[correct], conf[~correct]
    if pos.size == 0 or neg.size == 0:
        return None
    from scipy.stats import mannwhitneyu

    u = mannwhitneyu(pos, neg, alternative="two-sided").statistic
    return float(u / (pos.size * neg.size))


def _bin_index(conf: np.ndarray, bins: int) -> np.ndarray:
    """The equal-width bin of each confidence (a confidence of exactly 1 in the last bin)."""
    return np.minimum((conf * bins).astype(int), bins - 1)


def _calibrated_outcomes(conf: np.ndarray, draws: int, seed: int) -> np.ndarray:
    """(draws, N) outcomes of a perfectly calibrated predictor: each right with probability conf."""
    return np.random.default_rng(seed).random((int(draws), conf.size)) < conf


def ece(conf, correct, bins: int = 15):
    """The ECE of ``correct`` (N,) -> a float, or of several outcome sets (..., N) -> one each."""
    conf, correct = np.asarray(conf, float), np.asarray(correct, float)
    if conf.size == 0:
        return float("nan")
    idx = _bin_index(conf, bins)
    total = np.zeros(correct.shape[:-1])
    for b in np.unique(idx):
        m = idx == b
        total += m.sum() / conf.size * np.abs(correct[..., m].mean(axis=-1) - conf[m].mean())
    return float(total) if total.ndim == 0 else total


def ece_consistency(conf, correct, bins: int = 15, draws: int = 1000, seed: int = 0) -> dict:
    """{"ece_floor", "ece_floor_90", "ece_p"}: the median and 90th percentile of the ECE of the
    confidences ``conf`` when outcomes are drawn as Bernoulli(conf) (a perfectly calibrated
    predictor's, same bins), and P(that ECE >= the observed one).  Seeded: the same numbers each run."""
    conf = np.asarray(conf, float)
    if conf.size == 0:
        return {"ece_floor": float("nan"), "ece_floor_90": float("nan"), "ece_p": float("nan")}
    e = ece(conf, _calibrated_outcomes(conf, draws, seed), bins)  # (draws,)
    return {
        "ece_floor": float(np.median(e)),
        "ece_floor_90": float(np.percentile(e, 90)),
        "ece_p": float((e >= ece(conf, correct, bins) - 1e-12).mean()),
    }


def reliability(conf, correct, bins: int = 15, draws: int = 1000, seed: int = 0) -> dict:
    """Per-bin count, mean confidence and accuracy (for the reliability diagram), and the range
    (5th-95th percentile, ``calibrated_lo`` / ``calibrated_hi``) of the accuracy that perfectly
    calibrated confidences would show in that bin with its trials (consistency bars: outcomes drawn
    as Bernoulli(conf), ``draws`` seeded draws): a bin's accuracy outside its bar is more than noise."""
    conf, correct = np.asarray(conf, float), np.asarray(correct, float)
    idx = _bin_index(conf, bins)
    sims = _calibrated_outcomes(conf, draws, seed)
    rows = []
    for b in range(bins):
        m = idx == b
        lo, hi = np.percentile(sims[:, m].mean(axis=1), [5, 95]) if m.any() else (None, None)
        rows.append(
            {
                "lo": b / bins,
                "hi": (b + 1) / bins,
                "n": int(m.sum()),
                "confidence": float(conf[m].mean()) if m.any() else None,
                "accuracy": float(correct[m].mean()) if m.any() else None,
                "calibrated_lo": None if lo is None else float(lo),
                "calibrated_hi": None if hi is None else float(hi),
            }
        )
    return {"bins": rows}


def brier(p, y) -> float:
    p = np.asarray(p, float)
    onehot = np.zeros_like(p)
    onehot[np.arange(len(p)), np.asarray(y)] = 1.0
    return float(((p - onehot) ** 2).sum(axis=1).mean())


def risk_coverage(conf, correct) -> tuple[np.ndarray, np.ndarray]:
    """(coverage, risk), both (N,), most confident first (stable order on ties)."""
    conf, correct = np.asarray(conf, float), np.asarray(correct, bool)
    order = np.argsort(-conf, kind="stable")
    err = (~correct[order]).astype(float)
    n = np.arange(1, conf.size + 1)
    return n / conf.size, np.cumsum(err) / n


def aurc(conf, correct) -> float:
    _, risk = risk_coverage(conf, correct)
    return float(risk.mean()) if risk.size else float("nan")


def selective_accuracy(conf, correct, coverage: float = 0.5) -> float:
    conf, correct = np.asarray(conf, float), np.asarray(correct, bool)
    k = max(1, math.ceil(coverage * conf.size))
    order = np.argsort(-conf, kind="stable")[:k]
    return float(correct[order].mean())


def summary(p, y, bins: int = 15) -> dict:
    """Every number above for one set of predictions."""
    conf, correct = top_confidence(p, y)
    return {
        "n": int(len(conf)),
        "accuracy": float(correct.mean()),
        "auroc": auroc(conf, correct),
        "ece": ece(conf, correct, bins),
        **ece_consistency(conf, correct, bins),
        "brier": brier(p, y),
        "aurc": aurc(conf, correct),
        "selective_accuracy_50": selective_accuracy(conf, correct, 0.5),
        "mean_confidence": float(conf.mean()),
    }


def early_decisions(p_history: np.ndarray, y: np.ndarray, threshold: float) -> dict:
    """Commit to the top class at the first step whose top probability reaches ``threshold``
    (else at the last step).  p_history (N, T, K).  Accuracy, earliness (mean fraction observed
    at the decision) and their harmonic mean HM = 2 acc (1 - earliness) / (acc + 1 - earliness)."""
    p = np.asarray(p_history, float)
    N, T, _ = p.shape
    t_dec, reached = commit_steps(p.max(-1), threshold)
    pred = p[np.arange(N), t_dec].argmax(-1)
    acc = float((pred == np.asarray(y)).mean())
    earl = float(((t_dec + 1) / T).mean())
    hm = 2 * acc * (1 - earl) / (acc + 1 - earl) if acc + 1 - earl > 0 else 0.0
    return {
        "threshold": float(threshold),
        "accuracy": acc,
        "earliness": earl,
        "harmonic_mean": float(hm),
        "decided_before_end": float(reached.mean()),
        "step": t_dec.tolist(),
        "pred": pred.tolist(),
    }


def commit_steps(top_p: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """The commit-at decision: per trial, the first step whose top probability reaches
    ``threshold`` (else the last step), and whether it was reached.  top_p (N, T) or (T,)."""
    top = np.atleast_2d(np.asarray(top_p, float))
    hit = top >= threshold
    reached = hit.any(1)
    return np.where(reached, hit.argmax(1), top.shape[1] - 1), reached


def latency_ms(step_ms) -> dict:
    """The per-step latency a run reports: median and 99th percentile (ms)."""
    ms = np.asarray(step_ms, float)
    return {"step_ms_p50": float(np.percentile(ms, 50)), "step_ms_p99": float(np.percentile(ms, 99))}


def by_fraction(p_history, y, fractions=(0.25, 0.5, 0.75, 1.0), bins: int = 15) -> list[dict]:
    """``summary`` of the probabilities after round(f T) observed steps, for each fraction f."""
    p = np.asarray(p_history, float)
    T = p.shape[1]
    out = []
    for f in fractions:
        t = max(1, int(round(f * T))) - 1
        out.append({"fraction": float(f), "step": t + 1, **summary(p[:, t], y, bins)})
    return out
