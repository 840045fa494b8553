"""The running cost of recognition by synthesis: after n observed steps, the cost of each
hypothesis (inference/hypotheses.py), one observation at a time, O(hypotheses x re-timings) per
control step; a class's cost is the lowest over its hypotheses and re-timings.

``cost="grid"`` (``RunningCost``): the summed squared error over the prefix of position and
velocity (``velocity_weight`` w times the step difference), in the network's scaled units, for
every re-timing; optionally a translation inferred in closed form (the mean difference along the
prefix, with a Gaussian prior of weight ``offset_prior`` steps).  ``cost="dtw"`` (``DTWCost``): the
DTW of the prefix against each hypothesis's first n steps.  With ``refine`` > 0 the refinement of
inference/refine.py works on top of the DTW (``running_cost``).
"""

from __future__ import annotations

import numpy as np

from cernet_cli.inference.config import InferConfig
from cernet_cli.inference.hypotheses import Hypotheses


class _StreamCost:
    """What both running costs share: the observed step's features, position and weighted
    velocity, as ``features()`` computes them for a whole trajectory."""

    B: int
    D: int
    hyp: Hypotheses
    prev: np.ndarray | None

    def _features(self, y_t: np.ndarray) -> np.ndarray:
        """(B, D) scaled observation -> (B, 2D)."""
        y_t = np.asarray(y_t, dtype=float).reshape(self.B, self.D)
        v = np.zeros_like(y_t) if self.prev is None else y_t - self.prev
        self.prev = y_t
        return np.concatenate([y_t, self.hyp.velocity_weight * v], axis=-1)

    def path(self, b: int, k: int) -> np.ndarray:
        """The positions (T, D) of class k's best hypothesis (as re-timed) for trial b."""
        J = self.hyp.bank.shape[1]
        s, j = divmod(int(self.best_flat[b, k]), J)
        return self.hyp.positions[s, j]


class RunningCost(_StreamCost):
    """The cost of every (trial, re-timing, hypothesis), one observation at a time."""

    def __init__(self, hyp: Hypotheses, batch: int):
        self.hyp = hyp
        S, J, T, F = hyp.bank.shape
        self.D = F // 2
        self.B = int(batch)
        self.cost = np.zeros((self.B, S, J))
        self.lam = hyp.cfg.offset_prior
        self.sum_d = np.zeros((self.B, S, J, self.D)) if self.lam is not None else None
        self.prev: np.ndarray | None = None
        self.t = 0
        self.best_flat: np.ndarray | None = None
        self.exclude: np.ndarray | None = None  # (B, J) hypotheses left out (calibration)

    def observe(self, y_t: np.ndarray) -> np.ndarray:
        """One step of every trial (B, D) scaled -> class costs (B, K)."""
        f = self._features(y_t)  # (B, F)
        tb = min(self.t, self.hyp.T - 1)
        d = f[:, None, None, :] - self.hyp.bank[None, :, :, tb, :]  # (B, S, J, F)
        self.cost += (d * d).sum(-1)
        self.t += 1
        c = self.cost
        if self.lam is not None:
            self.sum_d += d[..., : self.D]
            c = c - (self.sum_d**2).sum(-1) / (self.t + self.lam)
        if self.exclude is not None:
            c = np.where(self.exclude[:, None, :], np.inf, c)
        ck, self.best_flat = self.hyp.class_min(c)
        return ck


class DTWCost(_StreamCost):
    """cost = "dtw": after n steps, the DTW (summed squared feature distance along the best path,
    both ends aligned, Sakoe-Chiba band ``band``; 0: none) of the observed prefix against each
    hypothesis's first n steps, i.e. the diagonal C[n, n] of the DTW matrix, one row per step;
    with ``end_window`` e, against its first j steps for the best j within n +- round(e n):
    min over those j of C[n, j] (the start stays aligned)."""

    def __init__(self, hyp: Hypotheses, batch: int):
        self.hyp = hyp
        _, J, T, F = hyp.bank.shape
        self.D = F // 2
        self.B = int(batch)
        from cernet_cli.inference.dtw_row import dtw_row

        self.s = np.ascontiguousarray(hyp.bank[0], dtype=np.float64)  # (J, T, F)
        self._row = dtw_row  # compiled (numba, cached on disk): one pass over trials x hypotheses x band
        self.row = np.full((self.B, J, T + 1), np.inf)  # C[i, 0..T] of the last row
        self.row[:, :, 0] = 0.0
        self.prev: np.ndarray | None = None
        self.t = 0
        self.best_flat: np.ndarray | None = None
        self.exclude: np.ndarray | None = None  # (B, J) hypotheses left out (calibration)
        self.end_window = hyp.cfg.end_window  # read once: observe() is the per-step loop

    def observe(self, y_t: np.ndarray) -> np.ndarray:
        f = self._features(y_t)  # (B, F)
        T = self.s.shape[1]
        i = self.t + 1  # DP row (1-based)
        band = self.hyp.cfg.band or T
        lo, hi = max(1, i - band), min(T, i + band)
        new = np.full_like(self.row, np.inf)
        # C[i, j] = |f - s[j-1]|^2 + min(C[i-1, j-1], C[i-1, j], C[i, j-1]) for j in lo..hi (inference/dtw_row.py)
        self._row(np.ascontiguousarray(f, dtype=np.float64), self.s, self.row, lo, hi, new)
        self.row = new
        self.t += 1
        n = min(i, T)
        k = int(round(self.end_window * n)) if self.end_window else 0
        c = new[:, :, n] if k == 0 else new[:, :, max(1, n - k) : min(T, n + k) + 1].min(-1)  # min over |j - n| <= k of C[i, j]
        c = c[:, None, :]  # (B, 1, J)
        if self.exclude is not None:
            c = np.where(self.exclude[:, None, :], np.inf, c)
        ck, self.best_flat = self.hyp.class_min(c)
        return ck


def refine_settings(cfg: InferConfig) -> dict | None:
    """The refinement's settings (inference/refine.py), None when it is off."""
    if not cfg.refine:
        return None
    return {"steps": cfg.refine, "top": cfg.refine_top, "prior": cfg.refine_prior}


def running_cost(hyp: Hypotheses, batch: int):
    """The per-step cost of ``hyp.cfg``: DTW or the re-timing grid, with the C refinement on top
    when ``refine`` > 0 (inference/refine.py)."""
    if hyp.cfg.refine:
        from cernet_cli.inference.refine import RefinedCost

        return RefinedCost(DTWCost(hyp, batch))
    return DTWCost(hyp, batch) if hyp.cfg.cost == "dtw" else RunningCost(hyp, batch)


def batch_costs(hyp: Hypotheses, y: np.ndarray, exclude: np.ndarray | None = None, progress=None) -> np.ndarray:
    """The class costs of ``hyp`` for y (B, T', D) scaled: after every step (B, T', K) after every step (B, T', K).
    ``exclude`` (B, J) bool: hypotheses left out of each trial's class minimum; ``progress(t)``
    after each step t = 1..T'."""
    run = running_cost(hyp, len(y))
    run.exclude = exclude
    out = np.empty((len(y), y.shape[1], hyp.K))
    for t in range(y.shape[1]):
        out[:, t] = run.observe(y[:, t])
        if progress is not None:
            progress(t + 1)
    return out
