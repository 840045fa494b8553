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

import time
from dataclasses import dataclass

import numpy as np
import torch

from cernet_cli.inference.config import ONEHOT_LOGIT, InferConfig, InferResult, StepResult, _numba_available
from cernet_cli.model.bptt import Want, loss_and_grads
from cernet_cli.model.kernels import NumbaWindow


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
        mh = self.m / (1 - b1**self.n)
        vh = self.v / (1 - b2**self.n)
        return C - a * mh / (vh.sqrt() + 1e-8)


# --- the engine -----------------------------------------------------------------------------
@dataclass
class _Window:
    first: int  # index of the window's first step in y / w
    h0: list | None  # start state per layer (BR, H), None: zero
    feedback: bool
    y: torch.Tensor  # (BR, L', D) observations from the start state on
    w: torch.Tensor  # (L',) loss weight per step: 1/L inside the window, 0 before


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
        self.y: list[torch.Tensor] = []  # observations (BR, D) per step, scaled
        self.h = [s[0] for s in self.net.zero_state(self.B * self.R)]  # online state (BR, H)
        self.stored: list[list[torch.Tensor]] = []  # online state before step t
        self.mse = torch.zeros(self.B * self.R, device=self.device, dtype=self.dtype)
        self.t = 0
        self.window_steps = 0
        self.past_pred: torch.Tensor | None = None  # (BR, L, D) window predictions of the last iteration
        self._numba = None
        self.kernel = cfg.kernel
        if self.kernel == "auto":
            self.kernel = "numba" if self.B * self.R == 1 and _numba_available() else "torch"
        if cfg.c_step == "local":  # the released local rule runs in torch only
            self.kernel = "torch"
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
        y = torch.stack(self.y[start : hi + 1], dim=1)  # (BR, L', D)
        w = torch.zeros(hi - start + 1, device=self.device, dtype=self.dtype)
        w[lo - start :] = 1.0 / L  # mean over the window
        return _Window(lo - start, h0, feedback, y, w)

    def window_grad(self, win: "_Window"):
        """dL/dC (BR, K) and the window's predictions (BR, L, D) with the current C."""
        self.window_steps += len(win.w) * self.B * self.R
        C = self.c_net()
        if self.cfg.c_step == "local":  # the released rule (inference/release.py)
            from cernet_cli.inference.release import local_c_delta

            dC, pred = local_c_delta(self.net, C, win.y, win.w, self.cfg.alpha_h)
        elif self._numba is not None:
            _, dC, pred = self._numba.batch(C, win.y, win.h0, win.w, win.feedback)
        else:
            _, _, dC, pred = loss_and_grads(
                self.net,
                C.unsqueeze(0),
                win.y.unsqueeze(0),
                Want(want_params=False, want_C=True, feedback=win.feedback),
                h0=None if win.h0 is None else [s.unsqueeze(0) for s in win.h0],
                weight=win.w,
            )
            dC, pred = dC[0], pred[0]
        if self.cfg.param == "softmax":  # chain rule through C = softmax(z)
            dC = C * (dC - (C * dC).sum(-1, keepdim=True))
        return dC, pred[:, win.first :]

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
            self.mse = (pred - win.y[:, win.first :]).pow(2).mean(dim=(1, 2))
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
        return StepResult(
            e.t - 1,
            C,
            order,
            [self.mem.classes[j] for j in order],
            _softmax(C)[order],
            float(e.mse[i]),
            fut,
            ms,
            observed=x[0],
            past=past,
        )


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
