"""Online class inference by past reconstruction (paper Sec. 3, Eq. 10; Sec. 4.4).

The network's weights stay fixed; only the class vector C is optimised.  C starts as
N(0, 0.1^2) noise.  At every control step t (or every k-th step), ``iters`` times:

  1. regenerate the predictions over the window [(t-W)+, t] with the current C,
  2. loss = mean over the window of 0.5 ||x_pred - x_obs||^2 (+ the alpha-weighted posterior
     terms of Eq. 7 when the regeneration uses posterior feedback),
  3. C <- C - step(dL/dC), the gradient back-propagated through the hierarchy and the window
     (``bptt.loss_and_grads``, the hand-written BPTT, or the numba kernel for one trial).

How the window is regenerated (``regen``):

``zero``  (the authors' released code): open loop (h_q = h_p, no observation fed back) from a
          zero state at t = 0 up to t; the loss covers the window [(t-W)+, t].  The regeneration
          grows with t (up to T steps), so late steps cost up to T/W times more.
``open``  sliding window, open loop from the *stored online state* at the window start:
          the engine also runs the network online over the observations (posterior feedback,
          C as it was at that step) and keeps the state before every step; the window
          [(t-W)+, t] starts from the stored state of step (t-W)+ and is regenerated open loop.
``feedback`` sliding window from the same stored state, but regenerated with posterior
          feedback from the observations inside the window (the training regime); the loss
          then includes the alpha_n ||e_n||^2 terms of Eq. 7.

Step rules (``optimizer``): ``sgd`` = the paper (C -= alpha_c * grad); ``norm`` = normalised
gradient (C -= alpha_c * grad / ||grad||, a step of fixed length alpha_c whatever the gradient
scale); ``adam`` = Adam on C with learning rate alpha_c (betas 0.9/0.999), its moments kept
across steps.  ``restarts`` R runs R independent C starts per trial side by side; at every step
the reported C is the restart whose window MSE is lowest.

Each step gives C, Top-1/Top-2, the past-reconstruction MSE (the confidence: mean over the
window and the 3 axes of (x_pred - x_obs)^2 in the network's scaled units, from the last
iteration's regeneration) and, if asked, the prediction of the next ``horizon`` steps under the
current C (open loop from the online state).

    mem = load_model("runs/F")
    rec = Recogniser(mem, InferConfig(optimizer="adam", alpha_c=0.05))
    for x in stream_of_tip_positions_m:
        r = rec.observe(x)
        print(r.top[:3], r.mse)
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from . import constants as K
from .bptt import loss_and_grads
from .model import LEAKY_SLOPE


ONEHOT_LOGIT = 5.0


class Optimizer(str, enum.Enum):
    sgd = "sgd"
    adam = "adam"
    norm = "norm"


class Regen(str, enum.Enum):
    zero = "zero"
    open = "open"
    feedback = "feedback"


class Kernel(str, enum.Enum):
    auto = "auto"       # numba for a single trial (live use) when numba imports, else torch
    torch = "torch"
    numba = "numba"


def _numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


class Param(str, enum.Enum):
    raw = "raw"
    softmax = "softmax"


class Init(str, enum.Enum):
    noise = "noise"
    onehot = "onehot"


@dataclass
class InferConfig:
    alpha_c: float = K.ALPHA_C
    window: int = K.WINDOW
    iters: int = K.N_ITER
    optimizer: str = "adam"             # "sgd" is the paper's rule (see paper())
    regen: str = "zero"
    every: int = 1                      # update C every k-th step (and always at the last)
    restarts: int = 1
    c_std: float = K.C_INIT_STD
    param: str = "softmax"              # "raw": C itself is optimised (paper); "softmax": C = softmax(z),
                                        # z optimised (z starts as the N(0, c_std^2) noise): C stays on the
                                        # simplex spanned by the one-hot vectors the network was trained on
    init: str = "noise"                 # "noise": N(0, c_std^2) (paper); "onehot": K restarts, one per
                                        # class one-hot, each plus the N(0, c_std^2) noise
    horizon: int = 0                    # steps of future prediction per step (0 = none)
    kernel: str = "auto"                # "numba": the single-trial kernel below (~7x faster than torch at
                                        # batch 1); "torch": batched; "auto": numba for one trial, else torch
    seed: int = 0

    def __post_init__(self):
        for name, kind in (("optimizer", Optimizer), ("regen", Regen), ("kernel", Kernel), ("param", Param),
                           ("init", Init)):
            try:
                setattr(self, name, kind(getattr(self, name)).value)
            except ValueError:
                raise ValueError(f"{name} must be one of {[k.value for k in kind]}, got {getattr(self, name)!r}") from None
        for name in ("window", "iters", "every", "restarts"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
            setattr(self, name, int(getattr(self, name)))
        if not (math.isfinite(self.alpha_c) and self.alpha_c > 0):
            raise ValueError(f"alpha_c must be > 0, got {self.alpha_c}")
        if self.c_std < 0 or self.horizon < 0:
            raise ValueError("c_std and horizon must be >= 0")

    @classmethod
    def paper(cls, **kw) -> "InferConfig":
        """The paper's rule exactly: plain gradient descent on raw C, alpha_c 2.5e-2, W 50, 15 iterations."""
        return cls(**{"optimizer": "sgd", "param": "raw", "regen": "zero", **kw})

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class StepResult:
    """What one control step gives (for one trial)."""
    t: int
    C: np.ndarray                       # (K,)
    top: list[int]                      # class indices, best first (all K)
    labels: list[str]                   # the same as class names
    scores: np.ndarray                  # softmax(C) in `top` order (a display aid, not the confidence)
    mse: float                          # past-reconstruction MSE (scaled units): the confidence
    future: np.ndarray | None           # (horizon, 3) metres
    step_ms: float
    observed: np.ndarray | None = None  # (3,) metres: this step's observation (for live views)
    past: np.ndarray | None = None      # (L, 3) metres: the last past reconstruction over the window

    @property
    def top1(self) -> str:
        return self.labels[0]

    @property
    def top2(self) -> str:
        return self.labels[1] if len(self.labels) > 1 else self.labels[0]


@dataclass
class InferResult:
    """A batch of B trials observed for T steps."""
    C_history: np.ndarray               # (B, T, K) C of the best restart after every step
    mse_history: np.ndarray             # (B, T) its past-reconstruction MSE
    classes: list[str]
    config: InferConfig
    wall_s: float
    step_ms: np.ndarray                 # (T,) wall time of each step for the whole batch
    window_steps: int = 0               # network steps evaluated (forward+backward), all trials

    @property
    def C(self) -> np.ndarray:
        """(B, K) final C."""
        return self.C_history[:, -1]

    @property
    def mse(self) -> np.ndarray:
        """(B,) final past-reconstruction MSE (the confidence)."""
        return self.mse_history[:, -1]

    @property
    def top1(self) -> np.ndarray:
        return np.argsort(-self.C, axis=1)[:, 0]

    @property
    def top2(self) -> np.ndarray:
        return np.argsort(-self.C, axis=1)[:, 1]

    def top_history(self, k: int = 2) -> np.ndarray:
        """(B, T, k) class indices at every step."""
        return np.argsort(-self.C_history, axis=2)[:, :, :k]


# --- optimisers on C ------------------------------------------------------------------------
class _Step:
    def __init__(self, cfg: InferConfig, shape, device, dtype):
        self.cfg = cfg
        self.m = torch.zeros(shape, device=device, dtype=dtype)
        self.v = torch.zeros(shape, device=device, dtype=dtype)
        self.n = 0

    def __call__(self, C: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        a = self.cfg.alpha_c
        if self.cfg.optimizer == "sgd":
            return C - a * g
        if self.cfg.optimizer == "norm":
            return C - a * g / (g.norm(dim=-1, keepdim=True) + 1e-12)
        self.n += 1
        b1, b2 = 0.9, 0.999
        self.m.mul_(b1).add_(g, alpha=1 - b1)
        self.v.mul_(b2).addcmul_(g, g, value=1 - b2)
        mh = self.m / (1 - b1 ** self.n)
        vh = self.v / (1 - b2 ** self.n)
        return C - a * mh / (vh.sqrt() + 1e-8)


# --- the engine -----------------------------------------------------------------------------
@dataclass
class _Window:
    first: int                          # index of the window's first step in y / w
    h0: list | None                     # start state per layer (BR, H), None: zero
    feedback: bool
    y: torch.Tensor                     # (BR, L', D) observations from the start state on
    w: torch.Tensor                     # (L',) loss weight per step: 1/L inside the window, 0 before


class PastReconstruction:
    """B trials (x R restarts) observed step by step, in the network's scaled units."""

    def __init__(self, mem, batch: int, cfg: InferConfig | None = None, T: int | None = None):
        self.mem, self.net = mem, mem.net
        self.cfg = cfg = cfg or InferConfig()
        if self.net.E != 1:
            raise ValueError("past reconstruction runs on one network (ensemble size 1)")
        Kc = self.net.cfg.n_classes
        self.B, self.R = int(batch), (Kc * cfg.restarts if cfg.init == "onehot" else cfg.restarts)
        self.T = int(T or mem.steps)
        p = self.net.W_o
        self.device, self.dtype = p.device, p.dtype
        g = torch.Generator().manual_seed(int(cfg.seed))
        C = torch.randn(self.B * self.R, Kc, generator=g, dtype=torch.float64) * cfg.c_std
        if cfg.init == "onehot":
            # a one-hot start per class (as a logit of ONEHOT_LOGIT with param='softmax': C ~ 0.85 one-hot)
            gain = ONEHOT_LOGIT if cfg.param == "softmax" else 1.0
            C += gain * torch.eye(Kc, dtype=torch.float64).repeat(cfg.restarts, 1).repeat(self.B, 1)
        self.C = C.to(self.device, self.dtype)
        self.opt = _Step(cfg, self.C.shape, self.device, self.dtype)
        self.y: list[torch.Tensor] = []               # observations (BR, D) per step, scaled
        self.h = [s[0] for s in self.net.zero_state(self.B * self.R)]   # online state (BR, H)
        self.stored: list[list[torch.Tensor]] = []    # online state before step t
        self.mse = torch.zeros(self.B * self.R, device=self.device, dtype=self.dtype)
        self.t = 0
        self.window_steps = 0
        self.past_pred: torch.Tensor | None = None    # (BR, L, D) window predictions of the last iteration
        self._numba = None
        self.kernel = cfg.kernel
        if self.kernel == "auto":
            self.kernel = "numba" if self.B * self.R == 1 and _numba_available() else "torch"
        if self.kernel == "numba":
            self._numba = NumbaWindow(self.net)

    def c_net(self) -> torch.Tensor:
        """The class vector the network sees (BR, K)."""
        return torch.softmax(self.C, dim=-1) if self.cfg.param == "softmax" else self.C

    # the batch index of the best restart of each trial
    def best(self) -> torch.Tensor:
        m = self.mse.view(self.B, self.R)
        return m.argmin(dim=1) + torch.arange(self.B, device=self.device) * self.R

    def window(self, lo: int, hi: int) -> "_Window":
        """What every iteration over the window [lo, hi] regenerates from and is scored against."""
        L = hi - lo + 1
        if self.cfg.regen == "zero":
            start, h0, feedback = 0, None, False
        else:
            start, h0, feedback = lo, list(self.stored[lo]), self.cfg.regen == "feedback"
        y = torch.stack(self.y[start:hi + 1], dim=1)                    # (BR, L', D)
        w = torch.zeros(hi - start + 1, device=self.device, dtype=self.dtype)
        w[lo - start:] = 1.0 / L                                         # mean over the window
        return _Window(lo - start, h0, feedback, y, w)

    def window_grad(self, win: "_Window"):
        """dL/dC (BR, K) and the window's predictions (BR, L, D) with the current C."""
        self.window_steps += len(win.w) * self.B * self.R
        C = self.c_net()
        if self._numba is not None:
            _, dC, pred = self._numba.batch(C, win.y, win.h0, win.w, win.feedback)
        else:
            _, _, dC, pred = loss_and_grads(self.net, C.unsqueeze(0), win.y.unsqueeze(0), feedback=win.feedback,
                                            h0=None if win.h0 is None else [s.unsqueeze(0) for s in win.h0],
                                            weight=win.w, want_params=False, want_C=True)
            dC, pred = dC[0], pred[0]
        if self.cfg.param == "softmax":                # chain rule through C = softmax(z)
            dC = C * (dC - (C * dC).sum(-1, keepdim=True))
        return dC, pred[:, win.first:]

    @torch.no_grad()
    def observe(self, x_norm: torch.Tensor, update: bool | None = None) -> None:
        """One control step: x_norm (B, D) scaled observation of every trial at step t."""
        cfg = self.cfg
        x = x_norm.to(self.device, self.dtype).repeat_interleave(self.R, dim=0)
        t = self.t
        self.y.append(x)
        self.stored.append([s for s in self.h])
        if update is None:
            update = (t % cfg.every == 0) or (t == self.T - 1)
        if update:
            win = self.window(max(t - cfg.window, 0), t)
            for _ in range(cfg.iters):
                dC, pred = self.window_grad(win)
                self.C = self.opt(self.C, dC)
            # the confidence: the last iteration's reconstruction (before its step on C)
            self.mse = (pred - win.y[:, win.first:]).pow(2).mean(dim=(1, 2))
            self.past_pred = pred
        # advance the online state with the observation (posterior feedback) under the current C
        cd = self.net.class_drive(self.c_net().unsqueeze(0))
        h_p, xp = self.net.predict([s.unsqueeze(0) for s in self.h], cd)
        h_q, _, _ = self.net.correct(h_p, xp, x.unsqueeze(0))
        self.h = [s[0] for s in h_q]
        self.t += 1

    @torch.no_grad()
    def future(self, steps: int) -> torch.Tensor:
        """Open-loop prediction of the next ``steps`` steps from the online state (BR, steps, D)."""
        pred, _, _ = self.net(self.c_net().unsqueeze(0), steps=steps, h0=[s.unsqueeze(0) for s in self.h])
        return pred[0]


def _softmax(c: np.ndarray) -> np.ndarray:
    e = np.exp(c - c.max())
    return e / e.sum()


class Recogniser:
    """The online API for live use: one trial, one observation (metres) per control step."""

    def __init__(self, mem, cfg: InferConfig | None = None, T: int | None = None, **kw):
        if cfg is None:
            cfg = InferConfig(**kw)
        self.mem, self.cfg = mem, cfg
        self.engine = PastReconstruction(mem, 1, cfg, T)

    @property
    def t(self) -> int:
        return self.engine.t

    def observe(self, x_metres) -> StepResult:
        t0 = time.perf_counter()
        e = self.engine
        x = np.asarray(x_metres, dtype=np.float64).reshape(1, 3)
        e.observe(torch.as_tensor(self.mem.scaler.to_norm(x)))
        i = int(e.best()[0])
        C = e.c_net()[i].cpu().numpy().astype(np.float64)
        fut = None
        if self.cfg.horizon:
            fut = self.mem.scaler.from_norm(e.future(self.cfg.horizon)[i].cpu().numpy().astype(np.float64))
        order = list(np.argsort(-C))
        ms = (time.perf_counter() - t0) * 1e3
        past = None if e.past_pred is None else self.mem.scaler.from_norm(e.past_pred[i].cpu().numpy().astype(np.float64))
        return StepResult(e.t - 1, C, order, [self.mem.classes[j] for j in order], _softmax(C)[order],
                          float(e.mse[i]), fut, ms, observed=x[0], past=past)


def infer_batch(mem, trajectories_m: np.ndarray, cfg: InferConfig | None = None, progress=None) -> InferResult:
    """Observe B recorded trajectories (B, T, 3) in metres, all trials batched."""
    cfg = cfg or InferConfig()
    traj = np.asarray(trajectories_m, dtype=np.float64)
    if traj.ndim != 3 or traj.shape[2] != 3:
        raise ValueError(f"trajectories must be (B, T, 3) metres, got {traj.shape}")
    B, T, _ = traj.shape
    eng = PastReconstruction(mem, B, cfg, T)
    y = torch.as_tensor(mem.scaler.to_norm(traj))
    Kc = eng.C.shape[1]
    C_hist = np.zeros((B, T, Kc), dtype=np.float32)
    mse_hist = np.zeros((B, T), dtype=np.float32)
    step_ms = np.zeros(T)
    t0 = time.perf_counter()
    for t in range(T):
        ts = time.perf_counter()
        eng.observe(y[:, t])
        best = eng.best()
        C_hist[:, t] = eng.c_net()[best].cpu().numpy()
        mse_hist[:, t] = eng.mse[best].cpu().numpy()
        step_ms[t] = (time.perf_counter() - ts) * 1e3
        if progress is not None:
            progress(t + 1, T)
    wall = time.perf_counter() - t0
    return InferResult(C_hist, mse_hist, list(mem.classes), cfg, wall, step_ms, eng.window_steps)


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
    def f(x, leaky):                                # the activation: tanh, or leaky ReLU
        if leaky:
            return x if x > 0 else slope * x
        return np.tanh(x)

    @numba.njit(cache=True, fastmath=True, inline="always")
    def df(fx, leaky):                              # f'(x) from f(x): 1 - f^2, or 1 | slope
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
    def window(W_r, b_r, W_hh, W_c, W_o, b_o, k, al, C, y, h0, w, feedback, leaky):
        # element-wise work fused into loops around the BLAS matrix-vector products
        N = len(W_r)
        L, D = y.shape
        one, two = np.float32(1.0), np.float32(2.0)
        cd = W_c @ C
        A = [np.empty((L, W_r[n].shape[0]), dtype=np.float32) for n in range(N)]
        G = [np.empty((L, W_r[n].shape[0]), dtype=np.float32) for n in range(N)]
        Lf = L if feedback else 1                   # posterior-feedback buffers only when used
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
                else:                               # open loop: h_q = h_p, so f(h_q) is last step's g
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
                    if feedback and not leaky:      # d f'(p)/dp = -2 f f' (tanh; 0 for leaky)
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

        def lst(ps):
            out = List()
            for p in ps:
                out.append(np.ascontiguousarray(p.detach()[0].cpu().numpy().astype(np.float32)))
            return out

        self.fn = fn
        self.W_r, self.b_r = lst(net.W_r), lst(net.b_r)
        W_hh = lst(net.W_hh)
        if len(W_hh) == 0:                          # single layer: typed list needs a type
            W_hh.append(np.zeros((1, 1), dtype=np.float32))
        self.W_hh = W_hh
        self.W_c = np.ascontiguousarray(net.W_c.detach()[0].cpu().numpy().astype(np.float32))
        self.W_o = np.ascontiguousarray(net.W_o.detach()[0].cpu().numpy().astype(np.float32))
        self.b_o = np.ascontiguousarray(net.b_o.detach()[0].cpu().numpy().astype(np.float32))
        self.k = np.array([float(v) for v in net.inv_tau], dtype=np.float32)
        self.al = np.array([float(v) for v in net.alpha], dtype=np.float32)
        self.nodes = list(net.cfg.nodes)
        self.leaky = net.cfg.activation == "leaky_relu"
        self._zero = List()                         # the zero start state (the kernel only reads it)
        for H in self.nodes:
            self._zero.append(np.zeros(H, dtype=np.float32))
        # compile (or load from numba's cache) now, not at the first live step: a first-call JIT
        # takes seconds, during which a person moving the arm would not be observed
        for feedback in (False, True):
            self.one(np.zeros(self.W_c.shape[1], np.float32), np.zeros((1, self.W_o.shape[0]), np.float32),
                     None, np.ones(1, np.float32), feedback)

    def one(self, C: np.ndarray, y: np.ndarray, h0, w: np.ndarray, feedback: bool):
        if h0 is None:
            hl = self._zero
        else:
            from numba.typed import List
            hl = List()
            for s in h0:
                hl.append(np.ascontiguousarray(s, dtype=np.float32))
        return self.fn(self.W_r, self.b_r, self.W_hh, self.W_c, self.W_o, self.b_o, self.k, self.al,
                       np.ascontiguousarray(C, dtype=np.float32), np.ascontiguousarray(y, dtype=np.float32),
                       hl, np.ascontiguousarray(w, dtype=np.float32), bool(feedback), self.leaky)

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
        return (torch.tensor(losses, dtype=dt, device=dev), torch.as_tensor(np.stack(dCs)).to(dev, dt),
                torch.as_tensor(np.stack(preds)).to(dev, dt))


# --- live: a person moves the compliant arm, the model only observes -----------------------------
def recognise_live(mem, backend, cfg: InferConfig | None = None, steps: int | None = None,
                   reference: np.ndarray | None = None, on_step=None, countdown=None) -> tuple[np.ndarray, list[StepResult]]:
    """One live trial through the shared control loop: (steps, 3) observed, the per-step results.

    The arm is made compliant (a simulator with a demonstrator follows ``reference``), each tick
    the measured tip goes to the ``Recogniser``; the arm is stiffened again on exit, Ctrl-C
    included (the steps done so far are returned).
    """
    from .backend import BackendError
    from .loop import ControlLoop
    T = int(steps or mem.steps)
    loop = ControlLoop(backend)
    if not backend.features.can_compliant:
        raise BackendError(f"backend {backend.name!r} cannot be made compliant, so a person cannot move it")
    rec = Recogniser(mem, cfg, T)
    backend.home()
    if reference is not None and backend.features.can_demonstrate:
        backend.start_demonstration(reference)
    else:
        backend.set_compliant(True)
    if countdown is not None:
        countdown()
    obs, results = [], []
    loop.reset_clock()
    try:
        for t in range(T):
            x = loop.observe()
            r = rec.observe(x)
            obs.append(x)
            results.append(r)
            if on_step is not None:
                on_step(t, r)
            loop.tick()
    except KeyboardInterrupt:
        pass
    finally:
        backend.set_compliant(False)
    return np.asarray(obs).reshape(-1, 3), results
