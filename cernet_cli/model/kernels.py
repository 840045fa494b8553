"""The numba window kernel: one trial's past-reconstruction window (forward + BPTT for dL/dC)
in compiled code, so a live step with multi-large fits the 50 ms control period.
"""

from __future__ import annotations

import numpy as np
import torch

from cernet_cli.model.network import LEAKY_SLOPE

# --- the numba kernel: one trial's window forward + backward, no torch op overhead ------------
# At batch 1 torch is op-overhead bound (~3-7 us per op, ~60 ops per network step, ~750 network
# steps per control step with W = 50 and 15 iterations).  This kernel computes exactly what
# ``bptt.loss_and_grads(..., want_params=False, want_C=True)`` computes for one trial (tanh or leaky ReLU),
# with BLAS matrix-vector products called from compiled code.  numba is optional
# (``pip install numba``); it is imported only when kernel="numba" is asked for.
_NUMBA_FN = None


def _numba_fn():
    global _NUMBA_FN
    if _NUMBA_FN is not None:
        return _NUMBA_FN
    try:
        import numba
    except ImportError:
        raise ValueError("kernel 'numba' needs numba: pip install numba") from None

    slope = np.float32(LEAKY_SLOPE)

    @numba.njit(cache=True, fastmath=True, inline="always")
    def f(x, leaky):  # the activation: tanh, or leaky ReLU
        if leaky:
            return x if x > 0 else slope * x
        return np.tanh(x)

    @numba.njit(cache=True, fastmath=True, inline="always")
    def df(fx, leaky):  # f'(x) from f(x): 1 - f^2, or 1 | slope
        if leaky:
            return np.float32(1.0) if fx > 0 else slope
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

    _NUMBA_FN = window
    return window


class NumbaWindow:
    """Window loss, dL/dC and predictions per trial with the numba kernel (float32, tanh or leaky ReLU)."""

    def __init__(self, net):
        from numba.typed import List

        fn = _numba_fn()

        def per_layer(ps):  # a tuple of arrays, not a typed list: numba types it in C at each call
            return tuple(np.ascontiguousarray(p.detach()[0].cpu().numpy().astype(np.float32)) for p in ps)

        self.fn = fn
        self.W_r, self.b_r = per_layer(net.W_r), per_layer(net.b_r)
        # a single layer has no W_hh: one unused (1, 1) array keeps the tuple's type
        self.W_hh = per_layer(net.W_hh) or (np.zeros((1, 1), dtype=np.float32),)
        self.W_c = np.ascontiguousarray(net.W_c.detach()[0].cpu().numpy().astype(np.float32))
        self.W_o = np.ascontiguousarray(net.W_o.detach()[0].cpu().numpy().astype(np.float32))
        self.b_o = np.ascontiguousarray(net.b_o.detach()[0].cpu().numpy().astype(np.float32))
        self.k = np.array([float(v) for v in net.inv_tau], dtype=np.float32)
        self.al = np.array([float(v) for v in net.alpha], dtype=np.float32)
        # one argument for the kernel: a tuple of arrays and tuples of arrays, which numba's
        # dispatcher types without Python (a typed List costs ~0.2 ms per call there)
        self.weights = (self.W_r, self.b_r, self.W_hh, self.W_c, self.W_o, self.b_o, self.k, self.al)
        self.nodes = list(net.cfg.nodes)
        self.leaky = net.cfg.activation == "leaky_relu"
        self._zero = List()  # the zero start state (the kernel only reads it)
        for H in self.nodes:
            self._zero.append(np.zeros(H, dtype=np.float32))
        # compile (or load from numba's cache) now, not at the first live step: a first-call JIT
        # takes seconds, during which a person moving the arm would not be observed
        for feedback in (False, True):
            self.one(
                np.zeros(self.W_c.shape[1], np.float32),
                np.zeros((1, self.W_o.shape[0]), np.float32),
                None,
                np.ones(1, np.float32),
                feedback,
            )

    def one(self, C: np.ndarray, y: np.ndarray, h0, w: np.ndarray, feedback: bool):
        if h0 is None:
            hl = self._zero
        else:
            from numba.typed import List

            hl = List()
            for s in h0:
                hl.append(np.ascontiguousarray(s, dtype=np.float32))
        return self.fn(
            self.weights,
            np.ascontiguousarray(C, dtype=np.float32),
            np.ascontiguousarray(y, dtype=np.float32),
            hl,
            np.ascontiguousarray(w, dtype=np.float32),
            bool(feedback),
            self.leaky,
        )

    def batch(self, C: torch.Tensor, y: torch.Tensor, h0, w: torch.Tensor, feedback: bool):
        """C (B, K), y (B, L, D), h0 per layer (B, H) or None -> loss (B,), dC (B, K), pred (B, L, D)."""
        Cn, yn, wn = C.cpu().numpy(), y.cpu().numpy(), w.cpu().numpy()
        hn = None if h0 is None else [s.cpu().numpy() for s in h0]
        losses, dCs, preds = [], [], []
        for b in range(Cn.shape[0]):
            l, dC, X = self.one(Cn[b], yn[b], None if hn is None else [s[b] for s in hn], wn, feedback)
            losses.append(l)
            dCs.append(dC)
            preds.append(X)
        dev, dt = C.device, C.dtype
        return (
            torch.tensor(losses, dtype=dt, device=dev),
            torch.as_tensor(np.stack(dCs)).to(dev, dt),
            torch.as_tensor(np.stack(preds)).to(dev, dt),
        )
