"""The authors' released training regime (the release rule), written from the facts below.

No back-propagation.  Each epoch is one full-batch pass over all letters (h0 = 0, C the fixed
one-hot of each letter), with posterior feedback at every step, followed by one update from
*local* deltas, each summed over all T x B samples (e_h[n] = h_p[n] - h_q[n], eps = x - x_obs):

    dW_o     = sum_t eps_t^T f(h_p[0]_t)             db_o   = sum_t eps_t
    dW_c     = sum_t e_h[top]_t^T C                  db_r[n] = sum_t e_h[n]_t
    dW_r[n]  = sum_t e_h[n]_t^T f(h_q[n]_{t-1})
    dW_hh[n] = sum_t e_h[n]_t^T f(h_p[n+1]_{t-1})    (one step behind the forward pass, which
                                                      uses the upper prior of the same t)

The forward pass is the model's (``CERNet.predict``: priors top-down, same-t upper prior), and the
posterior is the released one:

    h_q[0] = clamp(h_p[0] - alpha_x f'(h_p[0]) * (eps W_o), -2, 2)
    h_q[n] = h_p[n] - alpha_h f'(h_p[n]) * (e_h[n-1] W_hh[n-1])          (alpha_h = 0.05, n > 0)

with alpha_x = 0.01 falling linearly to 0 at 80 % of the run (epoch 8,000 of 10,000).  Only the
bottom layer's posterior is stored for the update, so f(h_q[n > 0]) reads as f(0) = 0 and the
upper layers' W_r never change (``learn_upper_recurrent`` stores them, as the paper's text
implies).  All deltas of one network are clipped together to an L2 norm of 1.0, then a
hand-written Adam (0.9, 0.999, eps 1e-6) steps each group with its own learning rate.

Every departure from the paper's text is a field of ``ReleaseConfig`` (an ablation switch);
the defaults reproduce the released behaviour.  Like BPTT training, E seeds run side by side as
one ensemble (every weight has a leading seed axis); each member is clipped on its own, so each
is exactly the network its seed gives alone.

``ReleaseRun`` is the regime as a run of the shared loop (``training/loop.py``, a ``Rule``).
``cernet train --rule release`` lands here (``training.loop.train``).  The run folder is
the BPTT one (seed_NN.safetensors + seed_NN.json, run.json), so ``cernet evaluate``, ``generate``
and ``infer`` read it unchanged.  Each seed's JSON holds both loss normalisations, computed in
the training pass (with that epoch's feedback), minimum over epochs:

  min_loss / loss_history                    ours: Eq. 7 averaged over (t, letter),
                                             0.5 (||eps||^2 + sum_n alpha_n ||e_h[n]||^2) with
                                             this epoch's posterior rates
  min_loss_released / loss_history_released  the released code's: mean over (t, letter) of the
                                             sum over axes of eps^2 (twice ours' eps term)

The weights kept are the last epoch's (``keep='last'``, the release; ``best_epoch`` is then only
where the minimum was) or those of the epoch with the lowest released loss (``keep='best'``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from cernet_cli.model.network import LEAKY_SLOPE, CERNet, ModelConfig
from cernet_cli.training.config import ReleaseConfig, TrainConfig
from cernet_cli.training.parts import (
    BestSoFar,
    RunData,
    TrainResult,
    gradient_kernel,
    init_ensemble,
    saved_config,
    write_checkpoints,
)
from cernet_cli.training.resume import copy_into
from cernet_cli.training.schedules import alpha_x_at, decay_end_epoch

# --- the released constants --------------------------------------------------------------------
ALPHA_X = 0.01  # bottom-layer posterior rate at epoch 0 (= the presets' alpha[0])

ALPHA_H = 0.05  # posterior rate of every upper layer

CLAMP = 2.0  # |h_q[0]| <= 2 after the bottom posterior step

LR_OUT = 0.01  # W_o, b_o

LR_C = 0.005  # W_c

LR_HIDDEN = 0.005  # hidden layers bottom -> top: 0.005, ..., 0.005, top 0.01 (single: 0.005)

LR_TOP = 0.01

BETAS = (0.9, 0.999)

ADAM_EPS = 1e-6

CLIP = 1.0


# --- initialisation ------------------------------------------------------------------------------
def _rows(name: str, cfg: ModelConfig) -> int:
    """n of the released N(0, 1) / (10 n): the matrix's row count in the released layout."""
    kind, _, idx = name.partition(".")
    if kind in ("W_r", "W_hh"):
        return cfg.nodes[int(idx)]  # W_r[n]: its size; W_hh[n]: the lower layer's size
    if kind == "W_o":
        return cfg.nodes[0]  # the bottom layer's size
    if kind == "W_c":
        return cfg.n_classes  # the number of classes
    raise KeyError(name)


def release_init(cfg: ModelConfig, seeds: list[int]) -> CERNet:
    """An ensemble initialised as the released code does; member i depends on seeds[i] only."""
    net = CERNet(cfg, len(seeds))
    with torch.no_grad():
        for i, s in enumerate(seeds):
            g = torch.Generator().manual_seed(int(s))
            for name, p in net.named_parameters():
                z = torch.randn(tuple(p.shape[1:]), generator=g, dtype=torch.float64)
                scale = 100.0 if name.startswith("b_") else 10.0 * _rows(name, cfg)
                p[i].copy_(z / scale)
    return net


# --- learning rates ------------------------------------------------------------------------------
def group_lrs(cfg: ModelConfig, rc: ReleaseConfig | None = None) -> dict[str, float]:
    """Learning rate per parameter: W_o/b_o, W_c, and per hidden layer for its W_r, b_r and
    the W_hh just below it (W_hh[n-1], which carries layer n down to layer n-1)."""
    rc = rc or ReleaseConfig()
    N = len(cfg.nodes)
    hidden = list(rc.lr_hidden) if rc.lr_hidden is not None else ([LR_HIDDEN] if N == 1 else [LR_HIDDEN] * (N - 1) + [LR_TOP])
    if len(hidden) != N:
        raise ValueError(f"lr_hidden needs one rate per layer ({N}), got {hidden}")
    lrs = {"W_o": rc.lr_out, "b_o": rc.lr_out, "W_c": rc.lr_c}
    for n in range(N):
        lrs[f"W_r.{n}"] = lrs[f"b_r.{n}"] = float(hidden[n])
        if n > 0:
            lrs[f"W_hh.{n - 1}"] = float(hidden[n])
    return lrs


# --- one pass: forward with the released posterior, and the local deltas -----------------------
@dataclass
class LocalPass:
    loss_released: torch.Tensor  # (E,) mean over (t, letter) of sum over axes eps^2
    loss: torch.Tensor  # (E,) Eq. 7 averaged over (t, letter), the rates of this pass
    deltas: dict[str, torch.Tensor] | None = None
    pred: torch.Tensor | None = field(default=None, repr=False)  # (E, B, T, D)
    grad_norm: torch.Tensor | None = None  # (E,) L2 norm of all deltas before clipping (set by ReleaseRule)


def _activation_derivative(net: CERNet):
    """f'(h) from (h, f(h)) in as few ops as the activation allows."""
    if net.cfg.activation == "leaky_relu":
        one, slope = net.W_o.new_tensor(1.0), net.W_o.new_tensor(LEAKY_SLOPE)
        return lambda h, fh: torch.where(h > 0, one, slope)  # 1 where h > 0, the slope elsewhere
    return lambda h, fh: 1.0 - fh * fh  # tanh: 1 - f(h)^2


@dataclass
class _Steps:
    """What the deltas need from every step, as lists over t of (E, B, H) tensors."""

    Fq: list  # per layer: f(h_q[n]_{t-1}) (only layers whose W_r learns)
    Fup: list  # per layer n < top: f(h_p[n+1]_{t-1})
    Eh: list  # per layer: e_h[n]_t = h_p[n]_t - h_q[n]_t (then stacked to (E, T, B, H))
    G0: list  # f(h_p[0]_t)
    EPS: list  # eps_t = x_t - x_obs_t
    X: list  # x_t


def _released_pass(
    net: CERNet, C: torch.Tensor, y: torch.Tensor, rate: list[float], clamp: float | None, learn_upper_recurrent: bool
) -> _Steps:
    """The forward pass with the released posterior at every step (rate = [alpha_x, alpha_h, ...])."""
    N, T, top = net.n_layers, y.shape[2], net.n_layers - 1
    f, df = net.f, _activation_derivative(net)
    k = [1.0 / t for t in net.cfg.tau]  # 1 / tau_n
    W_rT = [W.mT for W in net.W_r]
    W_hhT = [W.mT for W in net.W_hh]
    b_r = [b.unsqueeze(1) for b in net.b_r]
    top_drive = net.class_drive(C) + b_r[top]  # C W_c^T + b_r[top], the same at every step
    s = _Steps([[] for _ in range(N)], [[] for _ in range(N - 1)], [[] for _ in range(N)], [], [], [])
    h_q = net.zero_state(C.shape[1])
    g_prev = net.zero_state(C.shape[1])  # f(h_p[n]_{t-1}), zero before the first step
    for t in range(T):
        # priors, top layer first (the model's Eq. 2 written out: the same as CERNet.predict)
        h_p, g = [None] * N, [None] * N
        for n in reversed(range(N)):
            a = f(h_q[n])
            if n == 0 or learn_upper_recurrent:
                s.Fq[n].append(a)
            if n == top:
                u = torch.baddbmm(top_drive, a, W_rT[n])
            else:
                s.Fup[n].append(g_prev[n + 1])
                u = torch.baddbmm(torch.baddbmm(b_r[n], g[n + 1], W_hhT[n]), a, W_rT[n])
            h_p[n] = torch.lerp(h_q[n], u, k[n])  # (1 - 1/tau) h_q + (1/tau) u
            g[n] = f(h_p[n])
        x = torch.baddbmm(net.b_o.unsqueeze(1), g[0], net.W_o.mT)
        eps = x - y[:, :, t]
        # the released posterior, bottom-up
        S = torch.bmm(eps, net.W_o)  # eps W_o
        for n in range(N):
            q = torch.addcmul(h_p[n], df(h_p[n], g[n]), S, value=-rate[n])  # h_p - alpha f'(h_p) S
            if n == 0 and clamp is not None:
                q.clamp_(-clamp, clamp)
            e = h_p[n] - q
            s.Eh[n].append(e)
            h_q[n] = q
            if n < top:
                S = torch.bmm(e, net.W_hh[n])  # e_h[n] W_hh[n] drives layer n+1
        s.G0.append(g[0])
        s.EPS.append(eps)
        s.X.append(x)
        g_prev = g
    return s


def _local_deltas(net: CERNet, C: torch.Tensor, s: _Steps, learn_upper_recurrent: bool) -> dict[str, torch.Tensor]:
    """The local deltas, each summed over all T x B samples: one matmul over all steps each."""
    E, N, top = net.E, net.n_layers, net.n_layers - 1

    def rows(xs):  # T x (E, B, H) or (E, T, B, H) -> (E, T*B, H)
        x = xs if torch.is_tensor(xs) else torch.stack(xs, 1)
        return x.reshape(E, -1, x.shape[-1])

    e_rows = [rows(s.Eh[n]) for n in range(N)]
    eps_rows = rows(s.EPS)
    d = {
        "W_o": torch.bmm(eps_rows.mT, rows(s.G0)),
        "b_o": eps_rows.sum(1),
        "W_c": torch.bmm(s.Eh[top].sum(1).mT, C),
    }  # C is the same at every t
    for n in range(N):
        if n == 0 or learn_upper_recurrent:
            d[f"W_r.{n}"] = torch.bmm(e_rows[n].mT, rows(s.Fq[n]))
        else:
            d[f"W_r.{n}"] = torch.zeros_like(net.W_r[n])  # the stored upper posterior is zero
        d[f"b_r.{n}"] = e_rows[n].sum(1)
        if n < top:
            d[f"W_hh.{n}"] = torch.bmm(e_rows[n].mT, rows(s.Fup[n]))
    return d


@torch.no_grad()
def local_pass(
    net: CERNet,
    C: torch.Tensor,
    y: torch.Tensor,
    alpha_x: float,
    alpha_h: float = ALPHA_H,
    clamp: float | None = CLAMP,
    learn_upper_recurrent: bool = False,
    mean_deltas: bool = False,
) -> LocalPass:
    """One full-batch pass with posterior feedback at every step, its losses and the local deltas.

    C (E, B, K) the class vectors; y (E or 1, B, T, D) the observations (scaled units).
    """
    E, N = net.E, net.n_layers
    B, T, D = C.shape[1], y.shape[2], y.shape[3]
    rate = [float(alpha_x)] + [float(alpha_h)] * (N - 1)
    s = _released_pass(net, C, y.expand(E, B, T, D), rate, clamp, learn_upper_recurrent)
    s.Eh = [torch.stack(e, 1) for e in s.Eh]  # (E, T, B, H_n), stacked once
    s.EPS = torch.stack(s.EPS, 1)  # (E, T, B, D)
    sq = s.EPS.pow(2).sum(-1)  # (E, T, B)
    eq7 = sq + sum(rate[n] * s.Eh[n].pow(2).sum(-1) for n in range(N))
    out = LocalPass(sq.mean((1, 2)), 0.5 * eq7.mean((1, 2)), pred=torch.stack(s.X, 2))
    out.deltas = _local_deltas(net, C, s, learn_upper_recurrent)
    if mean_deltas:
        for v in out.deltas.values():
            v.div_(T * B)
    return out


# --- clipping and the optimiser ------------------------------------------------------------------
def clip_deltas(deltas: dict[str, torch.Tensor], max_norm: float = CLIP) -> torch.Tensor:
    """Scale each network's deltas (all of them together) to an L2 norm <= max_norm; returns the norms (E,)."""
    sq = sum(v.flatten(1).pow(2).sum(1) for v in deltas.values())
    norms = sq.sqrt()
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for v in deltas.values():
        v.mul_(scale.view(-1, *([1] * (v.dim() - 1))))
    return norms


class Adam:
    """Adam with a learning rate per parameter: p -= lr * m_hat / (sqrt(v_hat) + eps).
    Element-wise, so the ensemble axis needs nothing special."""

    def __init__(self, params: dict[str, torch.Tensor], lrs: dict[str, float], betas=BETAS, eps: float = ADAM_EPS):
        self.lrs, self.betas, self.eps = dict(lrs), tuple(betas), float(eps)
        self.m = {k: torch.zeros_like(p) for k, p in params.items()}
        self.v = {k: torch.zeros_like(p) for k, p in params.items()}
        self.t = 0

    @torch.no_grad()
    def step(self, params: dict[str, torch.Tensor], deltas: dict[str, torch.Tensor]) -> None:
        self.t += 1
        b1, b2 = self.betas
        c1, c2 = 1 - b1**self.t, 1 - b2**self.t
        for k, p in params.items():
            g, m, v = deltas[k], self.m[k], self.v[k]
            m.mul_(b1).add_(g, alpha=1 - b1)
            v.mul_(b2).addcmul_(g, g, value=1 - b2)
            p.sub_(self.lrs[k] * (m / c1) / ((v / c2).sqrt_().add_(self.eps)))

    def state_dict(self) -> dict:
        return {"t": self.t, "m": self.m, "v": self.v}


# --- the rule ------------------------------------------------------------------------------------
class ReleaseRule:
    """The released regime on an ensemble ``net``: ``epoch(e)`` = one pass + one update."""

    def __init__(self, net: CERNet, C: torch.Tensor, y: torch.Tensor, epochs: int, rc: ReleaseConfig | None = None):
        self.net, self.rc, self.epochs = net, rc or ReleaseConfig(), int(epochs)
        self.C, self.y = C.expand(net.E, *C.shape[-2:]), y
        self.params = dict(net.named_parameters())
        self.lrs = group_lrs(net.cfg, self.rc)
        self.adam = Adam(self.params, self.lrs)
        self.alpha_x0 = float(self.rc.alpha_x if self.rc.alpha_x is not None else net.cfg.alpha[0])

    def alpha_x(self, epoch: int) -> float:
        return alpha_x_at(epoch, self.epochs, self.alpha_x0, self.rc.alpha_x_decay, self.rc.decay_end)

    @property
    def decay_end_epoch(self) -> int | None:
        return decay_end_epoch(self.epochs, self.rc.decay_end) if self.rc.alpha_x_decay else None

    kernel = "torch"  # "numba": the compiled pass (model/kernels.numba_local_pass), the same numbers to float tolerance

    def forward(self, epoch: int) -> LocalPass:
        """The pass of epoch ``epoch`` with the current weights: its losses and (unclipped) deltas."""
        rc = self.rc
        args = (self.net, self.C, self.y, self.alpha_x(epoch), rc.alpha_h, rc.clamp, rc.learn_upper_recurrent, rc.mean_deltas)
        if self.kernel == "numba":
            from cernet_cli.model.kernels import numba_local_pass

            released, loss, deltas, pred = numba_local_pass(*args)
            return LocalPass(released, loss, deltas, pred)
        return local_pass(*args)

    def update(self, out: LocalPass) -> None:
        """Clip the pass's deltas (per network, all together) and take one Adam step."""
        out.grad_norm = clip_deltas(out.deltas, self.rc.clip)
        self.adam.step(self.params, out.deltas)

    def epoch(self, epoch: int) -> LocalPass:
        out = self.forward(epoch)
        self.update(out)
        return out


def init_network(cfg: ModelConfig, seeds: list[int], rc: ReleaseConfig) -> CERNet:
    if rc.init == "release":
        return release_init(cfg, seeds)
    return init_ensemble(cfg, seeds)


# --- the run --------------------------------------------------------------------------------------
LOSS_OURS = "Eq. 7 averaged over time steps and letters, 0.5 (||eps||^2 + sum_n alpha_n ||e_n||^2), this epoch's rates"

LOSS_RELEASED = "mean over (t, letter) of the sum over axes of (x - x_obs)^2 (the released code's)"


@dataclass
class ReleaseResult(TrainResult):
    """A release-rule run: ``min_loss``/``history`` in our normalisation, ``*_released`` in the release's."""

    min_loss_released: list[float] = None
    last_loss: list[float] = None
    last_loss_released: list[float] = None
    history_released: np.ndarray = None
    release: dict = None  # the run's ReleaseConfig

    def summary(self) -> dict:
        s = super().summary()
        s.update(rule="release", lr=None, release=self.release, loss={"min_loss": LOSS_OURS, "min_loss_released": LOSS_RELEASED})
        for row, mr, ll, llr in zip(s["seeds"], self.min_loss_released, self.last_loss, self.last_loss_released):
            row.update(min_loss_released=mr, last_loss=ll, last_loss_released=llr)
        return s


class _Record:
    """Per seed: both losses per epoch, their minima, and (keep='best') the weights of the best epoch."""

    def __init__(self, params, epochs: int):
        self.best = BestSoFar(params, epochs)  # over the released loss: the run's reported minimum
        self.ours = np.zeros((epochs, params[0].shape[0]), dtype=np.float32)
        self.min_ours = np.full(params[0].shape[0], np.inf)
        self.done = 0

    def update(self, epoch: int, ours: np.ndarray, released: np.ndarray) -> None:
        self.best.update(epoch, released)
        self.ours[epoch] = ours
        self.min_ours = np.minimum(self.min_ours, ours)
        self.done = epoch + 1

    def seed_info(self, i: int) -> dict:
        d, h, r = self.done, self.ours[: self.done, i], self.best.history[: self.done, i]
        return {
            "best_epoch": int(self.best.epoch[i]),
            "min_loss": float(self.min_ours[i]),
            "min_loss_released": float(self.best.loss[i]),
            "epochs_done": d,
            "last_loss": float(h[-1]) if d else None,
            "last_loss_released": float(r[-1]) if d else None,
            "loss_history": [round(float(v), 8) for v in h],
            "loss_history_released": [round(float(v), 8) for v in r],
        }


def _info(rule: ReleaseRule, epochs: int, device: str) -> dict:
    rc = rule.rc
    return {
        "rule": "release",
        "epochs": epochs,
        "release": rc.to_dict(),
        "lrs": rule.lrs,
        "alpha_x0": rule.alpha_x0,
        "alpha_x_zero_at_epoch": rule.decay_end_epoch,
        "betas": list(rule.adam.betas),
        "adam_eps": rule.adam.eps,
        "grad_clip": rc.clip,
        "loss": {"min_loss": LOSS_OURS, "min_loss_released": LOSS_RELEASED},
        "kept": rc.keep,
        "device": device,
    }


class ReleaseRun:
    """The released regime on one run (a ``training.loop.Rule``): the rule, the record of both
    losses, and its resume state (weights, the hand-written Adam's moments and step, the record)."""

    def __init__(self, config: TrainConfig, data: RunData, out: Path | None):
        rc, cfg = config.rule, data.cfg
        self.cfg, self.epochs, self.out, self.seed_list, self.rc = cfg, config.epochs, out, data.seed_list, rc
        self.net = init_network(cfg, self.seed_list, rc).to(device=config.device, dtype=data.dtype)
        self.rule = ReleaseRule(self.net, data.C, data.x, self.epochs, rc)
        self.rule.kernel = gradient_kernel(config)  # numba | torch: what computes the pass
        self.rec = _Record(list(self.net.parameters()), self.epochs)
        self.names = list(self.rule.params)
        self.info = {**data.info(), "training": _info(self.rule, self.epochs, config.device)}
        self.settings = data.settings("release", saved_config(config, data.identity), self.info)

    def epoch(self, epoch: int):
        p = self.rule.forward(epoch)  # losses of the current weights, and their deltas
        ours = p.loss.cpu().numpy()
        self.rec.update(epoch, ours, p.loss_released.cpu().numpy())
        self.rule.update(p)
        return ours, self.rec.min_ours

    def write(self, done: int, final: bool = False) -> None:
        weights = self.rec.best.weights if self.rc.keep == "best" else list(self.net.parameters())
        write_checkpoints(self.out, self.cfg, self.seed_list, weights, self.info, self.rec.seed_info)

    def state(self, done: int):
        r, a = self.rule, self.rule.adam
        tensors = {
            **{f"param.{n}": p for n, p in r.params.items()},
            **{f"adam.m.{n}": a.m[n] for n in self.names},
            **{f"adam.v.{n}": a.v[n] for n in self.names},
            **self.rec.best.state(self.names, done, history="history_released"),
            "history": torch.as_tensor(self.rec.ours[:done]),
            "min_ours": torch.as_tensor(self.rec.min_ours),
        }
        return tensors, {"adam_t": a.t}

    def restore(self, t, meta: dict, done: int) -> None:
        r, a, rec = self.rule, self.rule.adam, self.rec
        copy_into(r.params, t, "param.", self.names)
        copy_into(a.m, t, "adam.m.", self.names)
        copy_into(a.v, t, "adam.v.", self.names)
        rec.best.restore(t, self.names, done, history="history_released")
        a.t = int(meta["adam_t"])
        rec.ours[:done] = t["history"].numpy()
        rec.min_ours[:] = t["min_ours"].numpy()
        rec.done = done

    def result(self, done: int, wall: float, interrupted: bool, resumed_from: int | None) -> ReleaseResult:
        rec = self.rec
        info_i = [rec.seed_info(i) for i in range(len(self.seed_list))]
        return ReleaseResult(
            self.out,
            self.cfg,
            self.seed_list,
            [r["min_loss"] for r in info_i],
            [r["best_epoch"] for r in info_i],
            rec.done,
            wall,
            interrupted,
            rec.ours[: rec.done],
            lr=None,
            truncate=None,
            resumed_from=resumed_from,
            min_loss_released=[r["min_loss_released"] for r in info_i],
            last_loss=[r["last_loss"] for r in info_i],
            last_loss_released=[r["last_loss_released"] for r in info_i],
            history_released=rec.best.history[: rec.done],
            release=self.rc.to_dict(),
        )

    def diverged(self, epoch: int) -> Exception:
        raise AssertionError("the released rule never reports divergence")
