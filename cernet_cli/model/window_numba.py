"""The compiled window kernel of ``model/kernels.py`` (numba): one trial's past-reconstruction
window, forward and backward, in one function body.

Module-level functions, so numba's on-disk cache (``cache=True``) finds them again in the next
process: compiled once per machine (~20 s), then loaded in a few seconds.  Imported only when the
numba kernel is asked for (``kernels._numba_fn``), never by ``import cernet_cli`` or the CLI.
"""

from __future__ import annotations

import numba
import numpy as np

from cernet_cli.model.network import LEAKY_SLOPE

SLOPE = np.float32(LEAKY_SLOPE)


@numba.njit(cache=True, fastmath=True, inline="always")
def f(x, leaky):  # the activation: tanh, or leaky ReLU
    if leaky:
        return x if x > 0 else SLOPE * x
    return np.tanh(x)


@numba.njit(cache=True, fastmath=True, inline="always")
def df(fx, leaky):  # f'(x) from f(x): 1 - f^2, or 1 | slope
    if leaky:
        return np.float32(1.0) if fx > 0 else SLOPE
    return np.float32(1.0) - fx * fx


@numba.njit(cache=True, fastmath=True)
def dfv(g, leaky):
    out = np.empty_like(g)
    for i in range(g.shape[0]):
        out[i] = df(g[i], leaky)
    return out


@numba.njit(cache=True, fastmath=True)
def window(weights, C, y, h0, w, feedback, leaky):
    # weights: the tuple NumbaWindow.weights; element-wise work fused into loops around the
    # BLAS matrix-vector products
    W_r, b_r, W_hh, W_c, W_o, b_o, k, al = weights
    N = len(W_r)
    L, D = y.shape
    one, two = np.float32(1.0), np.float32(2.0)
    cd = W_c @ C
    A = [np.empty((L, W_r[n].shape[0]), dtype=np.float32) for n in range(N)]
    G = [np.empty((L, W_r[n].shape[0]), dtype=np.float32) for n in range(N)]
    Lf = L if feedback else 1  # posterior-feedback buffers only when used
    Sx = [np.zeros((Lf, W_r[n].shape[0]), dtype=np.float32) for n in range(N)]
    Ex = [np.zeros((Lf, W_r[n].shape[0]), dtype=np.float32) for n in range(N)]
    EPS = np.empty((L, D), dtype=np.float32)
    X = np.empty((L, D), dtype=np.float32)
    q = [h0[n].copy() for n in range(N)]
    loss = 0.0
    for t in range(L):
        for n in range(N - 1, -1, -1):
            qn = q[n]
            H = qn.shape[0]
            a = A[n][t]
            if feedback or t == 0:
                for i in range(H):
                    a[i] = f(qn[i], leaky)
            else:  # open loop: h_q = h_p, so f(h_q) is last step's g
                a[:] = G[n][t - 1]
            u = W_r[n] @ a
            if n == N - 1:
                td = cd
            else:
                td = W_hh[n] @ G[n + 1][t]
            g = G[n][t]
            bn = b_r[n]
            kn = k[n]
            for i in range(H):
                pi = qn[i] + kn * (u[i] + bn[i] + td[i] - qn[i])
                qn[i] = pi
                g[i] = f(pi, leaky)
        x = W_o @ G[0][t] + b_o
        X[t] = x
        eps = x - y[t]
        EPS[t] = eps
        lt = np.sum(eps * eps)
        if feedback:
            S = eps @ W_o
            for n in range(N):
                g = G[n][t]
                e = al[n] * dfv(g, leaky) * S
                Sx[n][t] = S
                Ex[n][t] = e
                lt += al[n] * np.sum(e * e)
                q[n] -= e
                if n + 1 < N:
                    S = e @ W_hh[n]
        loss += 0.5 * float(w[t]) * float(lt)
    # backward through time
    Q = [np.zeros(W_r[n].shape[0], dtype=np.float32) for n in range(N)]
    du_buf = [np.zeros(W_r[n].shape[0], dtype=np.float32) for n in range(N)]
    dcd = np.zeros(cd.shape[0], dtype=np.float32)
    dd = [np.zeros(W_r[n].shape[0], dtype=np.float32) for n in range(N)]
    for t in range(L - 1, -1, -1):
        wt = w[t]
        if feedback:
            dS_up = np.zeros(1, dtype=np.float32)
            for n in range(N - 1, -1, -1):
                g = G[n][t]
                de = Ex[n][t] * (al[n] * wt) - Q[n]
                if n < N - 1:
                    de = de + W_hh[n] @ dS_up
                dS = dfv(g, leaky) * de * al[n]
                dd[n] = Sx[n][t] * de * al[n]
                dS_up = dS
            deps = EPS[t] * wt + W_o @ dS_up
        else:
            deps = EPS[t] * wt
        dg = deps @ W_o
        for n in range(N):
            g = G[n][t]
            a = A[n][t]
            Qn = Q[n]
            du = du_buf[n]
            ddn = dd[n]
            kn = k[n]
            H = Qn.shape[0]
            for i in range(H):
                d = df(g[i], leaky)
                dp = Qn[i] + dg[i] * d
                if feedback and not leaky:  # d f'(p)/dp = -2 f f' (tanh; 0 for leaky)
                    dp -= two * ddn[i] * g[i] * d
                du[i] = dp * kn
                Qn[i] = dp * (one - kn)
            r = du @ W_r[n]
            for i in range(H):
                Qn[i] += r[i] * df(a[i], leaky)
            if n + 1 < N:
                dg = du @ W_hh[n]
            else:
                dcd += du
    dC = dcd @ W_c
    return loss, dC, X
