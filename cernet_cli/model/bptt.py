"""Hand-written back-propagation through time for CERNet: the fast path for training and inference.

Autograd records every small op of every time step and computes every weight gradient one
step at a time.  Here the forward pass runs without a graph and stores what the backward pass
needs; the backward recursion over time carries only state gradients, and every weight gradient
is one large batched matmul over all T*B rows at the end.  The result is identical to autograd
on ``CERNet.forward`` (tests/test_bptt.py checks every gradient), about 2-3x faster on a CPU.

Notation as in network.py: a_n = f(h_q[n]_{t-1}), g_n = f(h_p[n]_t), d_n = f'(h_p[n]_t),
S_n the error signal reaching layer n, e_n = alpha_n d_n S_n, and Q_n = dL/dh_q[n]_t.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral
from typing import Any

import torch

from cernet_cli.model.network import CERNet


def _f_into(net: CERNet, x: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """f(x) written into ``out`` (a slice of a per-step buffer)."""
    if net.cfg.activation == "tanh":
        return torch.tanh(x, out=out)
    return out.copy_(net.f(x))


def _fprime_from_f(net: CERNet, a: torch.Tensor) -> torch.Tensor:
    if net.cfg.activation == "tanh":
        return 1.0 - a * a
    from cernet_cli.model.network import LEAKY_SLOPE

    return torch.where(a > 0, torch.ones_like(a), torch.full_like(a, LEAKY_SLOPE))


class _Tape:
    """What the forward pass stores for the backward pass: per-step tensors in (E, T, B, H)
    buffers written in place step by step (``buf.reshape(E, T*B, H)`` is then a free view for
    one matmul over all steps), or lists of T (E, B, H) tensors."""

    def __init__(self, net: CERNet, C: torch.Tensor, T: int):
        E, B = net.E, C.shape[1]
        self.E, self.B, self.T, self.N = E, B, T, net.n_layers
        self.k = [float(v) for v in net.inv_tau]
        self.al = [float(v) for v in net.alpha]
        self.W_r = [W.mT for W in net.W_r]
        self.W_hhT = [W.mT for W in net.W_hh]
        self.W_oT = net.W_o.mT
        self.buf = lambda h: torch.empty(E, T, B, h, device=C.device, dtype=C.dtype)  # noqa: E731
        H = net.cfg.nodes
        self.A = [self.buf(h) for h in H]  # a_n = f(h_q[n]_{t-1}) per step
        self.D: list[list[torch.Tensor]] = [[] for _ in H]  # d_n = f'(h_p[n]_t) per step
        self.G = [self.buf(h) for h in H]  # g_n = f(h_p[n]_t) per step
        self.S: list[list[torch.Tensor]] = [[] for _ in H]  # S_n, the error signal reaching layer n
        self.Ex = [self.buf(h) for h in H]  # e_n = alpha_n d_n S_n per step
        self.EPS: list[torch.Tensor] = []
        self.X: list[torch.Tensor] = []
        # filled by the backward pass: dL/du_n, dL/dS_n per step, dL/deps per step
        self.DU: list[torch.Tensor] = []
        self.DS: list[torch.Tensor] = []
        self.DEPS: list[Any] = []

    def cat(self, x):  # (E, T, B, H) buffer (a view) or T x (E, B, H) list -> (E, T*B, H)
        E, TB = self.E, self.T * self.B
        return x.reshape(E, TB, -1) if torch.is_tensor(x) else torch.stack(x, 1).reshape(E, TB, -1)


def _forward(net: CERNet, tp: _Tape, C, y, q, feedback: bool):
    """The network over all T steps (Eqs. 2-6), storing what the backward pass needs."""
    N, k, al = tp.N, tp.k, tp.al
    cd = torch.bmm(C, net.W_c.mT)
    cdb = cd + net.b_r[N - 1].unsqueeze(1)  # the top layer's constant drive, bias included
    for t in range(tp.T):
        p: list[Any] = [None] * N
        g: list[Any] = [None] * N
        for n in reversed(range(N)):  # priors, top layer first
            a = _f_into(net, q[n], tp.A[n][:, t])
            if n == N - 1:
                u = torch.baddbmm(cdb, a, tp.W_r[n])
            else:
                u = torch.baddbmm(torch.baddbmm(net.b_r[n].unsqueeze(1), g[n + 1], tp.W_hhT[n]), a, tp.W_r[n])
            p[n] = torch.lerp(q[n], u, k[n])
            g[n] = _f_into(net, p[n], tp.G[n][:, t])
        x = torch.baddbmm(net.b_o.unsqueeze(1), g[0], tp.W_oT)
        eps = x - y[:, :, t]
        tp.X.append(x)
        tp.EPS.append(eps)
        for n in range(N):
            tp.D[n].append(_fprime_from_f(net, g[n]))
        if feedback:  # posteriors, bottom-up
            S = torch.bmm(eps, net.W_o)
            for n in range(N):
                e_n = torch.mul(tp.D[n][t], S, out=tp.Ex[n][:, t]).mul_(al[n])
                tp.S[n].append(S)
                q[n] = p[n] - e_n
                if n + 1 < N:
                    S = torch.bmm(e_n, net.W_hh[n])
        else:
            q = p
    return q, cd


def _backward(net: CERNet, tp: _Tape, q, cd, w_t, feedback: bool, truncate: int | None):
    """The adjoint recursion over time; fills tp.DU, tp.DS, tp.DEPS and returns dL/d(C W_c^T)."""
    N, k, al, T = tp.N, tp.k, tp.al, tp.T
    H = net.cfg.nodes
    Q = [torch.zeros_like(qq) for qq in q]
    tp.DU = [tp.buf(h) for h in H]
    tp.DS = [tp.buf(h) for h in H]
    tp.DEPS = [None] * T
    dcd = torch.zeros_like(cd)
    tanh = net.cfg.activation == "tanh"
    for t in reversed(range(T)):
        wt = w_t[t]
        g = [tp.G[n][:, t] for n in range(N)]
        d = [tp.D[n][t] for n in range(N)]
        dd: list[Any] = [None] * N
        if feedback:
            dS_up: Any = None
            for n in reversed(range(N)):
                de = torch.sub(tp.Ex[n][:, t] * (al[n] * wt), Q[n])
                if dS_up is not None:
                    de = torch.baddbmm(de, dS_up, tp.W_hhT[n])
                de.mul_(al[n])  # alpha_n * dL/de_n
                dS_up = torch.mul(d[n], de, out=tp.DS[n][:, t])
                dd[n] = tp.S[n][t] * de
            deps = torch.baddbmm(tp.EPS[t] * wt, dS_up, tp.W_oT)
        else:
            deps = tp.EPS[t] * wt
        tp.DEPS[t] = deps
        dg = torch.bmm(deps, net.W_o)
        for n in range(N):
            if feedback and tanh:  # d/dp of f'(p) = -2 f f'
                dp = torch.addcmul(Q[n], torch.addcmul(dg, dd[n], g[n], value=-2.0), d[n])
            else:
                dp = torch.addcmul(Q[n], dg, d[n])
            du = torch.mul(dp, k[n], out=tp.DU[n][:, t])
            Q[n] = torch.addcmul(dp * (1.0 - k[n]), torch.bmm(du, net.W_r[n]), _fprime_from_f(net, tp.A[n][:, t]))
            if n + 1 < N:
                dg = torch.bmm(du, net.W_hh[n])
            else:
                dcd += du
        if truncate is not None and t % truncate == 0:  # a chunk starts at t: cut the flow back
            for qq in Q:
                qq.zero_()
    return dcd


def _weight_grads(tp: _Tape, C, dcd, feedback: bool) -> dict:
    """Every weight gradient as one batched matmul over all T*B rows."""
    cat, N = tp.cat, tp.N
    grads = {}
    for n in range(N):
        du = cat(tp.DU[n])
        grads[f"W_r.{n}"] = torch.bmm(du.mT, cat(tp.A[n]))
        grads[f"b_r.{n}"] = du.sum(1)
        if n + 1 < N:
            gW = torch.bmm(du.mT, cat(tp.G[n + 1]))
            if feedback:
                gW += torch.bmm(cat(tp.Ex[n]).mT, cat(tp.DS[n + 1]))
            grads[f"W_hh.{n}"] = gW
    grads["W_c"] = torch.bmm(dcd.mT, C)
    deps = cat(tp.DEPS)
    gWo = torch.bmm(deps.mT, cat(tp.G[0]))
    if feedback:
        gWo += torch.bmm(cat(tp.EPS).mT, cat(tp.DS[0]))
    grads["W_o"] = gWo
    grads["b_o"] = deps.sum(1)
    return grads


@dataclass(frozen=True)
class Want:
    """What ``loss_and_grads`` computes, checked once when built (a ValueError names the field):
    the weight gradients (``want_params``, training) and dL/dC (``want_C``, class inference);
    ``feedback``: the posterior update at every step (training regime) or not (open-loop
    regeneration: h_q = h_p, loss on eps only); ``truncate`` K: truncated BPTT in chunks [0, K),
    [K, 2K), ...: no gradient flows from one chunk into the states of the one before (K = 1: each
    step's error trains only through that step, a learning rule local in time; None: full BPTT)."""

    want_params: bool = True
    want_C: bool = False
    feedback: bool = True
    truncate: int | None = None

    def __post_init__(self) -> None:
        for name in ("want_params", "want_C", "feedback"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"Want: {name} must be True or False, got {getattr(self, name)!r}")
        t = self.truncate
        if t is not None:
            if not isinstance(t, Integral) or isinstance(t, bool) or t < 1:
                raise ValueError(f"Want: truncate must be a whole number >= 1 (or None for full BPTT), got {t!r}")
            object.__setattr__(self, "truncate", int(t))


_WANT = Want()


def want_of(want: Want | None) -> Want:
    """``want``, or the defaults for None; anything else (a dict of fields) is a TypeError."""
    if want is None:
        return _WANT
    if not isinstance(want, Want):
        raise TypeError(f"want must be a Want, got {type(want).__name__}")
    return want


@torch.no_grad()
def loss_and_grads(
    net: CERNet,
    C: torch.Tensor,
    y: torch.Tensor,
    want: Want | None = None,
    h0: list[torch.Tensor] | None = None,
    weight: torch.Tensor | float | None = None,
):
    """Loss of Eq. 7 and its gradients.

    C (E, B, K); y (E or 1, B, T, D) observations; ``want`` (a ``Want``; None: its defaults,
    the weight gradients of the training regime by full BPTT) says what is computed: with or
    without feedback, truncated or not, which gradients.  ``h0`` the start state (default zero);
    ``weight`` scales each step's loss (scalar or (T,) tensor); default 1/(B*T), i.e. the mean.
    Returns (loss per member (E,), {param name: grad} or None, dL/dC or None, predictions (E,B,T,D)).
    """
    w = want_of(want)
    want_params, want_C, feedback, truncate = w.want_params, w.want_C, w.feedback, w.truncate
    E, B, T = net.E, C.shape[1], y.shape[2]
    y = y.expand(E, B, T, y.shape[-1])
    if weight is None:
        weight = 1.0 / (B * T)
    w_t = weight if torch.is_tensor(weight) else torch.full((T,), float(weight), device=C.device, dtype=C.dtype)
    q = [h.expand(E, B, -1) for h in h0] if h0 is not None else net.zero_state(B)
    tp = _Tape(net, C, T)
    q, cd = _forward(net, tp, C, y, q, feedback)
    # Eq. 7, reduced once over all steps: 0.5 * sum_t w_t (||eps||^2 + sum_n alpha_n ||e_n||^2)
    pred = torch.stack(tp.X, 2)
    sq = torch.stack(tp.EPS, 0).pow(2).sum((2, 3))  # (T, E)
    if feedback:
        for n in range(tp.N):
            sq = sq + tp.al[n] * tp.Ex[n].pow(2).sum((2, 3)).T
    loss = 0.5 * (w_t.unsqueeze(1) * sq).sum(0)
    if not want_params and not want_C:
        return loss, None, None, pred
    dcd = _backward(net, tp, q, cd, w_t, feedback, truncate)
    dC = torch.bmm(dcd, net.W_c) if want_C else None
    if not want_params:
        return loss, None, dC, pred
    return loss, _weight_grads(tp, C, dcd, feedback), dC, pred
