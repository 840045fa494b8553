"""One row of the running DTW of ``costs.DTWCost``, compiled (numba): for every trial b and
hypothesis j, C[i, c] = |f_b - s_j[c-1]|^2 + min(C[i-1, c-1], C[i-1, c], C[i, c-1]) over the band's
columns lo..hi, in one pass (numpy would make a (B, J, T, F) difference and a Python loop over c).
Imported only when a DTW cost is built, never by ``import cernet_cli.cli``."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def dtw_row(f, s, up, lo, hi, new):
    """f (B, F) this step's features, s (J, T, F) the hypotheses', up (B, J, T+1) the last row;
    fills new (B, J, T+1) (inf outside lo..hi) with this row."""
    B, F = f.shape
    J = s.shape[0]
    for b in range(B):
        for j in range(J):
            left = np.inf
            for c in range(lo, hi + 1):
                d = 0.0
                for k in range(F):
                    x = f[b, k] - s[j, c - 1, k]
                    d += x * x
                best = min(up[b, j, c - 1], up[b, j, c], left)
                left = best + d
                new[b, j, c] = left
