"""The compiled training kernel: ``bptt.loss_and_grads`` for a whole ensemble in one numba call.

At this project's sizes (batches of 26 takes, at most a few hundred units, 100 sequential steps)
torch spends most of a training epoch between ops: ~40 small ops a network step, each a few to a
few hundred microseconds, the element-wise ones on strided slices.  Here one compiled function
runs the forward pass (Eqs. 2-6) and the adjoint recursion of ``model/bptt.py`` for one ensemble
member, the element-wise work fused into loops around BLAS matrix products, and the members run
in parallel (Python threads around a function that releases the GIL, one per core that
``compute.choose_threads`` gives).
The formulas are those of ``bptt._forward`` / ``_backward`` / ``_weight_grads`` line by line
(same notation: a_n = f(h_q[n]_{t-1}), g_n = f(h_p[n]_t), d_n = f'(h_p[n]_t), e_n, S_n, Q_n);
tests/test_bptt_numba.py checks losses and every gradient against the torch path.

Module-level functions, so numba's on-disk cache finds them again in the next process: compiled
once per machine (tens of seconds), then loaded in about a second.  Imported only when the numba
kernel is used (``model/kernels.py``), never by ``import cernet_cli`` or the CLI.
"""

from __future__ import annotations

import numba
import numpy as np

from cernet_cli.model.window_numba import SLOPE, df

F32 = np.float32


@numba.njit(cache=True, fastmath=True, inline="always")
def tanh(x):
    """tanh in float32 arithmetic that the compiler vectorises (libm's tanhf is called one value at
    a time and cost most of an epoch): Eigen's rational approximation (generic_fast_tanh_float),
    within 3e-7 of the true tanh everywhere (tests/test_bptt_numba.py)."""
    c = F32(7.90531110763549805)
    x = min(max(x, -c), c)
    x2 = x * x
    p = x2 * F32(-2.76076847742355e-16) + F32(2.00018790482477e-13)
    p = x2 * p + F32(-8.60467152213735e-11)
    p = x2 * p + F32(5.12229709037114e-08)
    p = x2 * p + F32(1.48572235717979e-05)
    p = x2 * p + F32(6.37261928875436e-04)
    p = x2 * p + F32(4.89352455891786e-03)
    q = x2 * F32(1.19825839466702e-06) + F32(1.18534705686654e-04)
    q = x2 * q + F32(2.26843463243900e-03)
    q = x2 * q + F32(4.89352518554385e-03)
    return x * p / q


@numba.njit(cache=True, fastmath=True, inline="always")
def f(x, leaky):  # the activation: tanh, or leaky ReLU
    if leaky:
        return x if x > 0 else SLOPE * x
    return tanh(x)


@numba.njit(cache=True, fastmath=True)
def _forward(e, weights, C, y, w, flags, tape, X):
    """One member's forward pass over all steps, storing the tape (A, G, Ex, Sx, EPS); returns its loss (Eq. 7)."""
    W_r, b_r, W_hh, W_c, W_o, b_o, k, al = weights
    feedback, leaky, clamp = flags[0], flags[1], flags[5]
    A, G, Ex, Sx, EPS = tape
    N = len(k)
    T, B, D = y.shape[1], y.shape[2], y.shape[3]
    ye = y[e] if y.shape[0] > 1 else y[0]
    Wo = W_o[e]
    bo = b_o[e]
    cd = np.dot(C[e], W_c[e].T)  # (B, H_top)
    q = [np.zeros((B, A[n].shape[2]), dtype=F32) for n in range(N)]
    loss = 0.0
    for t in range(T):
        for n in range(N - 1, -1, -1):  # priors, top layer first
            qn = q[n]
            H = qn.shape[1]
            a = A[n][t]
            for i in range(B):
                for j in range(H):
                    a[i, j] = f(qn[i, j], leaky)
            u = np.dot(a, W_r[n][e].T)
            if n == N - 1:
                td = cd
            else:
                td = np.dot(G[n + 1][t], W_hh[n][e].T)
            g = G[n][t]
            bn = b_r[n][e]
            kn = k[n]
            for i in range(B):
                for j in range(H):
                    p = qn[i, j] + kn * (u[i, j] + bn[j] + td[i, j] - qn[i, j])
                    qn[i, j] = p
                    g[i, j] = f(p, leaky)
        x = np.dot(G[0][t], Wo.T)  # (B, D)
        eps = EPS[t]
        yt = ye[t]
        lt = 0.0
        for i in range(B):
            for j in range(D):
                xv = x[i, j] + bo[j]
                X[e, i, t, j] = xv
                ev = xv - yt[i, j]
                eps[i, j] = ev
                lt += ev * ev
        if feedback:  # posteriors, bottom-up: h_q = h_p - e
            S = np.dot(eps, Wo)  # (B, H_0)
            for n in range(N):
                g = G[n][t]
                ex = Ex[n][t]
                sx = Sx[n][t]
                qn = q[n]
                an = al[n]
                bound = clamp >= 0 and n == 0  # the release rule's clamp of the bottom posterior
                for i in range(B):
                    for j in range(qn.shape[1]):
                        s = S[i, j]
                        sx[i, j] = s
                        ev = an * df(g[i, j], leaky) * s
                        if bound:
                            pv = qn[i, j]
                            ev = pv - min(max(pv - ev, -clamp), clamp)
                        ex[i, j] = ev
                        qn[i, j] -= ev
                        lt += an * ev * ev
                if n + 1 < N:
                    S = np.dot(ex, W_hh[n][e])
        loss += 0.5 * w[t] * lt
    return loss


@numba.njit(cache=True, fastmath=True)
def _backward(e, weights, w, flags, tape, adjoint):
    """The adjoint recursion over time of one member; fills the adjoint (DU, DS, DEPS) and returns dL/d(C W_c^T)."""
    W_r, W_hh, W_o, k, al = weights[0], weights[2], weights[4], weights[6], weights[7]
    feedback, leaky, trunc = flags[0], flags[1], flags[2]
    A, G, Ex, Sx, EPS = tape
    DU, DS, DEPS = adjoint
    N = len(k)
    T, B = EPS.shape[0], EPS.shape[1]
    Wo = W_o[e]
    Q = [np.zeros((B, A[n].shape[2]), dtype=F32) for n in range(N)]
    dd = [np.zeros((B, A[n].shape[2]), dtype=F32) for n in range(N)]
    dcd = np.zeros((B, A[N - 1].shape[2]), dtype=F32)
    two, one = F32(2.0), F32(1.0)
    for t in range(T - 1, -1, -1):
        wt = w[t]
        if feedback:
            dS_up = DS[N - 1][t]  # overwritten below before it is read
            for n in range(N - 1, -1, -1):
                ex = Ex[n][t]
                Qn = Q[n]
                H = Qn.shape[1]
                de = np.empty((B, H), dtype=F32)
                c = al[n] * wt
                for i in range(B):
                    for j in range(H):
                        de[i, j] = ex[i, j] * c - Qn[i, j]
                if n < N - 1:
                    de += np.dot(dS_up, W_hh[n][e].T)
                g = G[n][t]
                sx = Sx[n][t]
                ds = DS[n][t]
                ddn = dd[n]
                an = al[n]
                for i in range(B):
                    for j in range(H):
                        v = de[i, j] * an  # alpha_n * dL/de_n
                        ds[i, j] = df(g[i, j], leaky) * v
                        ddn[i, j] = sx[i, j] * v
                dS_up = ds
            deps = EPS[t] * wt + np.dot(DS[0][t], Wo.T)
        else:
            deps = EPS[t] * wt
        DEPS[t] = deps
        dg = np.dot(deps, Wo)  # (B, H_0)
        for n in range(N):
            g = G[n][t]
            Qn = Q[n]
            du = DU[n][t]
            ddn = dd[n]
            kn = k[n]
            H = Qn.shape[1]
            for i in range(B):
                for j in range(H):
                    d = df(g[i, j], leaky)
                    dp = Qn[i, j] + dg[i, j] * d
                    if feedback and not leaky:  # d f'(p)/dp = -2 f f' (tanh; 0 for leaky ReLU)
                        dp -= two * ddn[i, j] * g[i, j] * d
                    du[i, j] = dp * kn
                    Qn[i, j] = dp * (one - kn)
            r = np.dot(du, W_r[n][e])
            a = A[n][t]
            for i in range(B):
                for j in range(H):
                    Qn[i, j] += r[i, j] * df(a[i, j], leaky)
            if n + 1 < N:
                dg = np.dot(du, W_hh[n][e])
            else:
                dcd += du
        if trunc > 0 and t % trunc == 0:  # a chunk starts at t: cut the flow back
            for n in range(N):
                Q[n][:] = 0
    return dcd


@numba.njit(cache=True, fastmath=True)
def _weight_grads(e, C, feedback, tape, adjoint, dcd, grads):
    """Every weight gradient of one member as one matrix product over all T*B rows."""
    A, G, Ex, Sx, EPS = tape
    DU, DS, DEPS = adjoint
    # the gradients are written through ``grads[i]``: an array unpacked from this mixed tuple into a
    # name and then assigned into (``gW_c[e] = ...``) came back unwritten (numba 0.68)
    N = len(A)
    T, B = EPS.shape[0], EPS.shape[1]
    TB = T * B

    def rows(x):
        return x.reshape((TB, x.shape[2]))

    for n in range(N):
        du = rows(DU[n])
        grads[0][n][e] = np.dot(du.T, rows(A[n]))
        grads[1][n][e] = du.sum(axis=0)
        if n + 1 < N:
            gW = np.dot(du.T, rows(G[n + 1]))
            if feedback:
                gW += np.dot(rows(Ex[n]).T, rows(DS[n + 1]))
            grads[2][n][e] = gW
    grads[3][e] = np.dot(dcd.T, C[e])
    deps = rows(DEPS)
    gWo = np.dot(deps.T, rows(G[0]))
    if feedback:
        gWo += np.dot(rows(EPS).T, rows(DS[0]))
    grads[4][e] = gWo
    grads[5][e] = deps.sum(axis=0)


@numba.njit(cache=True, fastmath=True, nogil=True)
def member(e, weights, data, flags, out, grads, ws):
    """Loss (and gradients) of member e, written into ``out`` and ``grads``; the GIL released, so
    members run in parallel from Python threads.

    weights: (W_r, b_r, W_hh, W_c, W_o, b_o, k, al), per-layer tuples of (E, ...) arrays (a single
    layer's W_hh is one unused (E, 1, 1) array); data (C (E, B, K), y (E or 1, T, B, D) time-major,
    w (T,) loss weights); flags (feedback, leaky, truncate (0: full BPTT), want_params, want_C,
    clamp of the bottom posterior (< 0: none; the release rule's)); out (loss (E,), predictions
    (E, B, T, D), dL/dC (E, B, K)); grads: the weights' shapes; ws: the tape and the adjoint's
    buffers (A, G, Ex, Sx, EPS, DU, DS, DEPS; per layer (T, B, H_n)), reused from epoch to epoch
    (kernels.workspace): allocating them anew each epoch cost a third of it in page faults."""
    feedback, want_params, want_C = flags[0], flags[3], flags[4]
    C, y, w = data
    A, G, Ex, Sx, EPS, DU, DS, DEPS = ws
    tape = (A, G, Ex, Sx, EPS)
    out[0][e] = _forward(e, weights, C, y, w, flags, tape, out[1])
    if not (want_params or want_C):
        return
    adjoint = (DU, DS, DEPS)
    dcd = _backward(e, weights, w, flags, tape, adjoint)
    if want_C:
        out[2][e] = np.dot(dcd, weights[3][e])
    if want_params:
        _weight_grads(e, C, feedback, tape, adjoint, dcd, grads)


@numba.njit(cache=True, fastmath=True, nogil=True)
def release_member(e, weights, C, y, flags, out, deltas, ws):
    """The released regime's pass of member e (training/rules/release.py ``local_pass``): the forward
    pass above with the released posterior (``weights``' rates are [alpha_x, alpha_h, ...], the
    bottom posterior clamped), then the local deltas, each summed over all T*B samples:
    dW_o = eps^T f(h_p[0]), db_o = sum eps, dW_c = (sum_t e_h[top])^T C, dW_r[n] = e_h[n]^T f(h_q[n]_{t-1})
    (the bottom layer's only, unless learn_upper), db_r[n] = sum e_h[n], dW_hh[n] = e_h[n]^T
    f(h_p[n+1]_{t-1}). flags (leaky, clamp (< 0: none), learn_upper, mean_deltas); out (released
    loss (E,), Eq. 7 loss (E,), predictions (E, B, T, D)); deltas: the weights' shapes; ws: the
    buffers of ``member`` (the tape's are used)."""
    leaky, clamp, learn_upper, mean = flags
    W_r = weights[0]
    N = len(W_r)
    T, B, D = y.shape[1], y.shape[2], y.shape[3]
    A, G, Ex, Sx, EPS = ws[0], ws[1], ws[2], ws[3], ws[4]
    w = np.full(T, 1.0 / (T * B), dtype=F32)
    out[1][e] = _forward(e, weights, C, y, w, (True, leaky, 0, False, False, clamp), (A, G, Ex, Sx, EPS), out[2])
    TB = T * B
    eps = EPS.reshape((TB, D))
    out[0][e] = float(np.sum(eps.astype(np.float64) ** 2)) / TB
    scale = F32(1.0 / TB) if mean else F32(1.0)
    for n in range(N):
        H = W_r[n].shape[1]
        eh = Ex[n].reshape((TB, H))
        if n == 0 or learn_upper:
            deltas[0][n][e] = np.dot(eh.T, A[n].reshape((TB, H))) * scale
        else:
            deltas[0][n][e] = 0  # the stored upper posterior is zero in the release
        deltas[1][n][e] = eh.sum(axis=0) * scale
        if n + 1 < N and T > 1:  # e_h[n]_t against f(h_p[n+1]_{t-1}): zero before the first step
            Hu, R = W_r[n + 1].shape[1], (T - 1) * B
            later, prev = Ex[n][1:].reshape((R, H)), G[n + 1][: T - 1].reshape((R, Hu))
            deltas[2][n][e] = np.dot(later.T, prev) * scale
        elif n + 1 < N:
            deltas[2][n][e] = 0
    top = Ex[N - 1].sum(axis=0)  # (B, H_top): e_h[top] summed over t
    deltas[3][e] = np.dot(top.T, C[e]) * scale
    deltas[4][e] = np.dot(eps.T, G[0].reshape((TB, G[0].shape[2]))) * scale
    deltas[5][e] = eps.sum(axis=0) * scale
