"""Online refinement of the class vector C by prediction-error minimisation (the paper's own
mechanism), on top of recognition by synthesis (``InferConfig.refine`` > 0, ``cernet infer --refine N``).

Synthesis (inference/recognisers.py) scores a fixed set of hypotheses, the class vectors of the training
demonstrations, each regenerated once: a person's take that lies *between* two stored takes is
only as close as the nearer of the two.  Here, while the person moves, the class vectors of the
best ``refine_top`` classes are moved by gradient steps so that the network's regeneration
explains the observed prefix, with a loss that tolerates timing:

    L(C) = [ DTW_n(G(C), y) + n * refine_prior * ||C - C_0||^2 ] / n

G(C) the open-loop generation from the zero state (paper Sec. 3), DTW_n exactly the cost
synthesis scores with (``cost="dtw"``: squared distance of position and weighted velocity summed
along the best alignment of the n observed steps with the hypothesis's first n steps, Sakoe-Chiba
band ``band``), C_0 the stored hypothesis the slot started from (a Gaussian prior: C stays near
the vectors the network was trained on).  n * L is the refined class's cost: the DTW plus the
prior's penalty, on the scale of the stored hypotheses' costs (for which C = C_0).

The gradient is exact: the (sub)gradient of the DTW along its optimal path (an alignment-based
squared cost is a weighted squared error on the aligned template steps), through the velocity
features, back through the network's open-loop recursion to C (model/bptt.py's recursion with
feedback off, compiled with numba, float64; tests/test_refine.py checks it against autograd).

Per control step, for every trial (live and batch run the same code):

1. the stored hypotheses' costs are updated (costs.DTWCost), then every slot's DTW against
   the grown prefix is recomputed (O(n^2) cells, compiled);
2. the slots follow the best ``refine_top`` classes: a class that leaves them frees its slot; a
   slot starts from its class's best stored hypothesis, and starts again from it whenever a
   stored take fits better than the refined vector;
3. ``refine`` gradient steps in all, round robin over the slots, from the ``MIN_STEPS``-th
   observation on: a normalised step of length eta on C, kept only if L decreases (then
   eta x 1.5, else eta x 0.5: a backtracking line search spread over control steps), so a
   refined class never scores worse than its best stored take;
4. a class's cost is the lower of its stored hypotheses' and its slot's; the softmax follows.

One gradient step costs one generation (forward, the whole horizon: the refined hypothesis also
gives the live view's future) and one backward pass over the prefix: about 5 ms of CPU with E,
so ``refine`` 1 misses the 10 ms live budget that synthesis alone meets.  Off by default: on the
models measured it lowered Top-1 (docs/inference.md, "Online C refinement").
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

ETA0 = 0.05  # first step length on C (a one-hot has norm 1)
ETA_MAX = 0.5
ETA_MIN = 1e-4
GROW, SHRINK = 1.5, 0.5
MIN_STEPS = 5  # no refinement before this many observations

# The compiled kernels (numba, cached on disk: compiled once per machine).  This module is imported
# only when the refinement is asked for (costs.running_cost), never by `import cernet_cli.cli`.


@numba.njit(cache=True, inline="always")
def _f(x, leaky):
    if leaky:
        return x if x > 0 else 0.01 * x
    return np.tanh(x)


@numba.njit(cache=True, inline="always")
def _df(fx, leaky):  # f'(x) from f(x)
    if leaky:
        return 1.0 if fx > 0 else 0.01
    return 1.0 - fx * fx


@numba.njit(cache=True)
def generate(weights, C, T, leaky):
    """Open loop from the zero state (h_q = h_p): predictions X (T, D) and the tape
    g_n = f(h_p[n]_t), all layers side by side (T, sum H) at column offsets ``off``.
    ``weights`` is the tuple ``Network.weights``."""
    W_r, b_r, W_hh, W_c, W_o, b_o, k, off = weights
    N = len(W_r)
    cd = W_c @ C
    Gc = np.empty((T, off[N]))
    X = np.empty((T, W_o.shape[0]))
    q = [np.zeros(W_r[n].shape[0]) for n in range(N)]
    for t in range(T):
        for n in range(N - 1, -1, -1):
            qn = q[n]
            H = qn.shape[0]
            if t == 0:  # f(h_q[n]_{-1}) = f(0) = 0
                u = np.zeros(H)
            else:  # open loop: f(h_q[n]_{t-1}) = g_n at t-1
                u = W_r[n] @ np.ascontiguousarray(Gc[t - 1, off[n] : off[n] + H])
            if n == N - 1:
                td = cd
            else:
                td = W_hh[n] @ np.ascontiguousarray(Gc[t, off[n + 1] : off[n + 2]])
            bn, kn = b_r[n], k[n]
            for i in range(H):
                p = qn[i] + kn * (u[i] + bn[i] + td[i] - qn[i])
                qn[i] = p
                Gc[t, off[n] + i] = _f(p, leaky)
        X[t] = W_o @ np.ascontiguousarray(Gc[t, 0 : off[1]]) + b_o
    return X, Gc


@numba.njit(cache=True)
def backward(weights, Gc, dX, L, leaky):
    """dL/dC of the open-loop generation, given dL/dX over its first L steps."""
    W_r, _, W_hh, W_c, W_o, _, k, off = weights
    N = len(W_r)
    Q = [np.zeros(W_r[n].shape[0]) for n in range(N)]
    dcd = np.zeros(W_c.shape[0])
    for t in range(L - 1, -1, -1):
        dg = np.ascontiguousarray(dX[t]) @ W_o
        for n in range(N):
            H = W_r[n].shape[0]
            Qn, kn = Q[n], k[n]
            du = np.empty(H)
            for i in range(H):
                dp = Qn[i] + dg[i] * _df(Gc[t, off[n] + i], leaky)
                du[i] = dp * kn
                Qn[i] = dp * (1.0 - kn)
            if t > 0:
                r = du @ W_r[n]
                for i in range(H):
                    Qn[i] += r[i] * _df(Gc[t - 1, off[n] + i], leaky)
            if n + 1 < N:
                dg = du @ W_hh[n]
            else:
                dcd += du
    return dcd @ W_c


@numba.njit(cache=True)
def dtw_grad(fy, fg, n, band, want):
    """DTW C[n, n] of fy[:n] against fg[:n] (squared distance per cell, both ends aligned,
    |i - j| <= band, 0: none) and its gradient with respect to fg[:n] along the optimal path."""
    F = fy.shape[1]
    Dm = np.full((n + 1, n + 1), np.inf)
    Dm[0, 0] = 0.0
    bw = band if band > 0 else n
    for i in range(1, n + 1):
        for j in range(max(1, i - bw), min(n, i + bw) + 1):
            c = 0.0
            for d in range(F):
                e = fy[i - 1, d] - fg[j - 1, d]
                c += e * e
            m = Dm[i - 1, j - 1]
            if Dm[i - 1, j] < m:
                m = Dm[i - 1, j]
            if Dm[i, j - 1] < m:
                m = Dm[i, j - 1]
            Dm[i, j] = m + c
    g = np.zeros((n, F))
    if want and np.isfinite(Dm[n, n]):
        i, j = n, n
        while True:
            for d in range(F):
                g[j - 1, d] += 2.0 * (fg[j - 1, d] - fy[i - 1, d])
            if i == 1 and j == 1:
                break
            bi, bj, best = i - 1, j - 1, Dm[i - 1, j - 1]
            if Dm[i - 1, j] < best:
                bi, bj, best = i - 1, j, Dm[i - 1, j]
            if Dm[i, j - 1] < best:
                bi, bj = i, j - 1
            i, j = bi, bj
    return Dm[n, n], g


class Network:
    """One network's weights as float64 arrays for the compiled open-loop kernels (member 0)."""

    def __init__(self, net):
        def arr(p):
            return np.ascontiguousarray(p.detach()[0].cpu().double().numpy())

        self.W_r, self.b_r = tuple(arr(p) for p in net.W_r), tuple(arr(p) for p in net.b_r)
        # a single layer has no W_hh: one unused (1, 1) array keeps the tuple's type
        self.W_hh = tuple(arr(p) for p in net.W_hh) or (np.zeros((1, 1)),)
        self.W_c, self.W_o, self.b_o = arr(net.W_c), arr(net.W_o), arr(net.b_o)
        self.k = np.array([float(v) for v in net.inv_tau])
        self.off = np.concatenate([[0], np.cumsum(net.cfg.nodes)]).astype(np.int64)
        self.leaky = net.cfg.activation == "leaky_relu"
        # one argument for the kernels: a tuple of arrays and tuples of arrays (one per layer),
        # which numba's dispatcher types without Python (typed Lists cost ~0.2 ms per call there)
        self.weights = (self.W_r, self.b_r, self.W_hh, self.W_c, self.W_o, self.b_o, self.k, self.off)
        self.gen, self.back, self.dtw = generate, backward, dtw_grad

    def generate(self, C: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
        """C (K,) -> predictions (T, D) scaled units and the tape for ``grad``."""
        return self.gen(self.weights, np.ascontiguousarray(C, dtype=np.float64), int(T), self.leaky)

    def grad(self, tape: np.ndarray, dX: np.ndarray) -> np.ndarray:
        """dL/dC from dL/dX (L, D) over the first L steps of the generation ``tape``."""
        dX = np.ascontiguousarray(dX, dtype=np.float64)
        return self.back(self.weights, tape, dX, len(dX), self.leaky)


def template_features(X: np.ndarray, w: float) -> np.ndarray:
    """hypotheses.features of one trajectory (T, D) -> (T, 2D)."""
    v = np.diff(X, axis=0, prepend=X[:1])
    return np.ascontiguousarray(np.concatenate([X, w * v], axis=-1))


def features_grad_to_positions(g: np.ndarray, w: float) -> np.ndarray:
    """dL/d(features) (n, 2D) -> dL/dX (n, D): position part plus the velocity part, whose
    step t is w (X_t - X_{t-1}) (0 at t = 0)."""
    D = g.shape[1] // 2
    dX = g[:, :D].copy()
    dv = w * g[1:, D:]
    dX[1:] += dv
    dX[:-1] -= dv
    return dX


@dataclass(frozen=True)
class PrefixLoss:
    """The settings of the refinement's loss L(C): the velocity weight ``w`` of the features, the
    DTW's Sakoe-Chiba ``band`` (0: none) and the weight ``prior`` of the Gaussian prior on C."""

    w: float
    band: int
    prior: float

    @classmethod
    def from_config(cls, cfg) -> PrefixLoss:
        """From an ``InferConfig`` (``velocity_weight``, ``band``, ``refine_prior``)."""
        assert cfg.velocity_weight is not None, "the weight is resolved first (config.scoring_config, in Hypotheses)"
        return cls(float(cfg.velocity_weight), int(cfg.band), float(cfg.refine_prior))


def prefix_loss(net: Network, C, C0, fy: np.ndarray, T: int, loss: PrefixLoss, want: bool = True):
    """n * L(C) on the observed features fy (n, F) and, with ``want``, dL/dC (of L, the per-step
    loss) and the generation (X, tape); ``loss`` holds the cost's settings (w, band, prior).  The
    function the refinement descends; exposed for tests."""
    w, band, prior = loss.w, loss.band, loss.prior
    n = len(fy)
    X, tape = net.generate(C, T)
    cost, g = net.dtw(np.ascontiguousarray(fy), template_features(X, w), n, int(band), want)
    dC_ = np.asarray(C, dtype=float) - C0
    total = cost + n * prior * float(dC_ @ dC_)
    if not want:
        return total, None, X, tape
    dC = net.grad(tape, features_grad_to_positions(g, w) / n) + 2.0 * prior * dC_
    return total, dC, X, tape


class _Slot:
    """One refined hypothesis: its class, start vector C0, current C, its generation and cost."""

    def __init__(self, k: int, C0: np.ndarray, X: np.ndarray):
        self.k, self.C0, self.C, self.X = int(k), C0.copy(), C0.copy(), X
        self.tape: np.ndarray | None = None
        self.eta = ETA0
        self.cost = np.inf  # n * L at the current prefix
        self.steps = 0  # accepted gradient steps


class TrialRefiner:
    """The refinement of one trial, one observation at a time (see the module docstring)."""

    def __init__(self, net: Network, hyp, cfg):
        self.net, self.hyp, self.cfg = net, hyp, cfg
        loss = PrefixLoss.from_config(cfg)
        self.w, self.band, self.prior = loss.w, loss.band, loss.prior
        self.fy: list[np.ndarray] = []
        self.prev: np.ndarray | None = None
        self.slots: list[_Slot] = []
        self.turn = 0
        self.tried = self.accepted = 0

    def _fy(self) -> np.ndarray:
        return np.ascontiguousarray(np.stack(self.fy))

    def _score(self, s: _Slot, fy: np.ndarray) -> None:
        """The slot's n * L on the grown prefix (its generation is known: no network step)."""
        n = len(fy)
        cost, _ = self.net.dtw(fy, template_features(s.X, self.w), n, self.band, False)
        d = s.C - s.C0
        s.cost = cost + n * self.prior * float(d @ d)

    def _assign(self, base: np.ndarray, best_j: np.ndarray) -> None:
        """Slots follow the best refine_top classes; a slot restarts from its class's best stored
        hypothesis when that fits better than the refined vector."""
        cost = base.copy()
        for s in self.slots:
            cost[s.k] = min(cost[s.k], s.cost)
        top = [int(k) for k in np.argsort(cost, kind="stable")[: self.cfg.refine_top] if np.isfinite(cost[k])]
        self.slots = [s for s in self.slots if s.k in top]
        have = {s.k for s in self.slots}
        for k in top:
            if k not in have:
                self.slots.append(self._seed(k, int(best_j[k]), base[k]))
        for i, s in enumerate(self.slots):
            if base[s.k] < s.cost * (1.0 - 1e-9):
                self.slots[i] = self._seed(s.k, int(best_j[s.k]), base[s.k])

    def _seed(self, k: int, j: int, cost: float) -> _Slot:
        s = _Slot(k, self.hyp.C[j], self.hyp.G[j])
        s.cost = float(cost)
        return s

    def _step(self, s: _Slot, fy: np.ndarray) -> None:
        """One gradient step on the slot's C, kept only if the loss falls."""
        n, T = len(fy), self.hyp.T
        if s.tape is None:  # a fresh slot: its generation's tape
            s.X, s.tape = self.net.generate(s.C, T)
            self._score(s, fy)
        _, g = self.net.dtw(fy, template_features(s.X, self.w), n, self.band, True)
        dC = self.net.grad(s.tape, features_grad_to_positions(g, self.w) / n) + 2.0 * self.prior * (s.C - s.C0)
        norm = float(np.linalg.norm(dC))
        self.tried += 1
        if not np.isfinite(norm) or norm == 0.0:
            return
        C1 = s.C - s.eta * dC / norm
        X1, tape1 = self.net.generate(C1, T)
        s1 = _Slot(s.k, s.C0, X1)
        s1.C = C1
        self._score(s1, fy)
        if s1.cost < s.cost:
            s.C, s.X, s.tape, s.cost = C1, X1, tape1, s1.cost
            s.eta = min(s.eta * GROW, ETA_MAX)
            s.steps += 1
            self.accepted += 1
        else:
            s.eta = max(s.eta * SHRINK, ETA_MIN)

    def observe(self, y_t: np.ndarray, base: np.ndarray, best_j: np.ndarray) -> np.ndarray:
        """One observation (D,) scaled, the stored hypotheses' class costs (K,) and the index of
        each class's best stored hypothesis -> class costs with the refined slots (K,)."""
        y_t = np.asarray(y_t, dtype=float)
        v = np.zeros_like(y_t) if self.prev is None else y_t - self.prev
        self.prev = y_t
        self.fy.append(np.concatenate([y_t, self.w * v]))
        fy = self._fy()
        for s in self.slots:
            self._score(s, fy)
        self._assign(base, best_j)
        if len(fy) >= MIN_STEPS and self.slots:
            for _ in range(int(self.cfg.refine)):
                self._step(self.slots[self.turn % len(self.slots)], fy)
                self.turn += 1
        out = base.copy()
        for s in self.slots:
            out[s.k] = min(out[s.k], s.cost)
        return out

    def path(self, k: int) -> np.ndarray | None:
        """The refined generation of class k when it beats the stored ones, else None."""
        for s in self.slots:
            if s.k == k and s.steps:
                return s.X
        return None


class RefinedCost:
    """A ``costs.DTWCost`` (``base``) with the refinement on top, for its batch of B trials (one
    TrialRefiner each); the same interface (``observe``, ``t``, ``best_flat``, ``path``)."""

    def __init__(self, base):
        hyp = base.hyp
        if hyp.cfg.cost != "dtw":
            raise ValueError("refinement needs cost 'dtw'")
        self.hyp, self.base = hyp, base
        net = Network(hyp.mem.net)
        self.trials = [TrialRefiner(net, hyp, hyp.cfg) for _ in range(base.B)]
        self.best_flat: np.ndarray | None = None
        self._won = np.zeros((base.B, hyp.K), dtype=bool)

    @property
    def t(self) -> int:
        return self.base.t

    @property
    def exclude(self):
        """Hypotheses left out of each trial's class minimum (calibration), as in DTWCost."""
        return self.base.exclude

    @exclude.setter
    def exclude(self, value) -> None:
        self.base.exclude = value

    def observe(self, y_t: np.ndarray) -> np.ndarray:
        base = self.base.observe(y_t)
        y = np.asarray(y_t, dtype=float).reshape(len(self.trials), -1)
        J = self.hyp.bank.shape[1]
        self.best_flat = self.base.best_flat
        out = np.empty_like(base)
        for b, tr in enumerate(self.trials):
            out[b] = tr.observe(y[b], base[b], self.best_flat[b] % J)
            self._won[b] = out[b] < base[b]
        return out

    def path(self, b: int, k: int) -> np.ndarray:
        """The winning generation of class k for trial b (scaled units, (T, D))."""
        X = self.trials[b].path(k) if self._won[b, k] else None
        return self.base.path(b, k) if X is None else X

    def stats(self) -> dict:
        tried = sum(t.tried for t in self.trials)
        acc = sum(t.accepted for t in self.trials)
        return {"gradient_steps": tried, "accepted": acc}
