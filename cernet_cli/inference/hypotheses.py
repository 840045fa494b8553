"""The hypotheses of recognition by synthesis: every hypothesis j is a class vector C_j of a known
class, the one-hot of each class and/or, with several demonstrations per class, a vector fitted
once per training demonstration (``fit_demo_C``: from the demo's one-hot, Adam on C so that the
open-loop generation reconstructs that demonstration; the weights stay fixed).  The network
generates each hypothesis open loop from the zero state: G_j (T, 3), what that class looks like
(paper Sec. 3, generation), once, before the first observation.  Each G_j is re-timed by a small
grid of time scales a and phase shifts b (``retime``: G_j(a t + b), linear interpolation, clipped
to [0, T-1]; the DTW cost does its own re-timing) and kept as feature templates (``features``:
position and weighted velocity): ``Hypotheses.bank``.
"""

from __future__ import annotations

import numpy as np
import torch

from cernet_cli.inference.config import InferConfig, scoring_config


@torch.no_grad()
def generate(mem, C: np.ndarray, T: int) -> np.ndarray:
    """Open-loop generation from the zero state: class vectors (J, K) -> (J, T, D), scaled units."""
    net = mem.net
    pred, _, _ = net(torch.as_tensor(np.asarray(C), dtype=net.W_o.dtype, device=net.W_o.device), steps=int(T))
    return pred[0].double().cpu().numpy()


def retime(G: np.ndarray, scales, shifts) -> np.ndarray:
    """(J, T, D) -> (S, J, T, D): every hypothesis re-timed t -> clip(a t + b, 0, T-1) for each
    (a, b) of scales x shifts (scale-major), linear interpolation."""
    J, T, D = G.shape
    t = np.arange(T, dtype=float)
    out = []
    for a in scales:
        for b in shifts:
            tw = np.clip(a * t + b, 0, T - 1)
            i0 = np.floor(tw).astype(int)
            i1 = np.minimum(i0 + 1, T - 1)
            w = (tw - i0)[None, :, None]
            out.append(G[:, i0] * (1 - w) + G[:, i1] * w)
    return np.stack(out)


def features(x: np.ndarray, velocity_weight: float) -> np.ndarray:
    """(..., T, D) -> (..., T, 2D): position and velocity_weight x (x_t - x_{t-1}) (0 at t = 0)."""
    v = np.diff(x, axis=-2, prepend=x[..., :1, :])
    return np.concatenate([x, velocity_weight * v], axis=-1)


def fit_demo_C(mem, y: np.ndarray, cls, iters: int = 300, lr: float = 0.05, progress=None) -> np.ndarray:
    """One class vector per demonstration (J, K): from the demo's one-hot, Adam on raw C so that
    the open-loop generation from the zero state reconstructs the whole demo (y (J, T, D) scaled;
    the loss is the mean over steps of 0.5 ||x - y||^2, gradients by the hand-written BPTT);
    ``progress(i)`` after each Adam step i = 1..iters."""
    from cernet_cli.model.bptt import Want, loss_and_grads

    net = mem.net
    dt, dev = net.W_o.dtype, net.W_o.device
    yt = torch.as_tensor(np.asarray(y), dtype=dt, device=dev).unsqueeze(0)
    K = net.cfg.n_classes
    C = torch.nn.functional.one_hot(torch.as_tensor(np.asarray(cls), device=dev), K).to(dt)
    m, v = torch.zeros_like(C), torch.zeros_like(C)
    T, want = yt.shape[2], Want(want_params=False, want_C=True, feedback=False)
    for i in range(1, int(iters) + 1):
        _, _, dC, _ = loss_and_grads(net, C.unsqueeze(0), yt, want, weight=1.0 / T)
        g = dC[0]
        m.mul_(0.9).add_(g, alpha=0.1)
        v.mul_(0.999).addcmul_(g, g, value=0.001)
        C = C - lr * (m / (1 - 0.9**i)) / ((v / (1 - 0.999**i)).sqrt() + 1e-8)
        if progress is not None:
            progress(i)
    return C.cpu().numpy().astype(np.float64)


class Hypotheses:
    """Regenerated hypotheses, re-timed, as feature templates: ``bank`` (S, J, T, F)."""

    def __init__(self, mem, C: np.ndarray, cls: np.ndarray, T: int, cfg: InferConfig, kind: str = "custom"):
        cfg = scoring_config(cfg, None)  # a weight left to calibration: the default one (build() resolves it first)
        self.C, self.cls, self.cfg, self.kind = np.asarray(C, dtype=float), np.asarray(cls, dtype=int), cfg, kind
        self.mem = mem
        self.K = len(mem.classes)
        self.T = int(T)
        self.G = generate(mem, self.C, self.T)  # (J, T, D)
        if cfg.cost == "dtw":  # DTW does the re-timing: one identity "re-timing"
            self.positions = self.G[None]
        else:
            self.positions = retime(self.G, cfg.time_scales, cfg.time_shifts)  # (S, J, T, D)
        assert cfg.velocity_weight is not None
        self.velocity_weight = cfg.velocity_weight  # what the observed steps' features are weighted by
        self.bank = features(self.positions, self.velocity_weight)  # (S, J, T, F)
        self._order = np.argsort(self.cls, kind="stable")  # hypotheses by class
        cs = self.cls[self._order]
        self._starts = np.flatnonzero(np.r_[True, cs[1:] != cs[:-1]])
        self._present = cs[self._starts]

    @classmethod
    def build(cls, mem, cfg: InferConfig, cal, T: int) -> "Hypotheses":
        """The hypotheses ``cfg.hypotheses`` asks for; the per-demo ones from ``cal`` (a
        ``calibration.Calibration`` or None)."""
        K = len(mem.classes)
        cfg = scoring_config(cfg, cal)  # the velocity weight the calibration was fitted at
        kind = cfg.hypotheses
        have_demos = cal is not None and cal.demo_C is not None
        if kind == "auto":
            kind = "demos" if have_demos else "onehot"
        if kind in ("demos", "both") and not have_demos:
            raise ValueError(
                f"hypotheses {kind!r} need per-demonstration class vectors: calibrate on the "
                "training demonstrations first (cernet infer --calibrate DATA)"
            )
        parts_C, parts_cls = [], []
        if kind in ("onehot", "both"):
            parts_C.append(np.eye(K))
            parts_cls.append(np.arange(K))
        if kind in ("demos", "both"):
            parts_C.append(cal.demo_C)
            parts_cls.append(np.array(mem.class_ids(cal.demo_labels)))
        return cls(mem, np.concatenate(parts_C), np.concatenate(parts_cls), T, cfg, kind)

    @property
    def n_templates(self) -> int:
        return self.bank.shape[0] * self.bank.shape[1]

    def class_min(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, S, J) costs -> (B, K) class costs and (B, K) flat index (s * J + j) of the best."""
        B, S, J = c.shape
        s_best = c.argmin(axis=1)  # (B, J) best re-timing
        cj = np.take_along_axis(c, s_best[:, None, :], axis=1)[:, 0]  # (B, J)
        order = self._order
        cs = cj[:, order]  # hypotheses grouped by class
        out = np.full((B, self.K), np.inf)
        arg = np.zeros((B, self.K), dtype=int)
        present = self._present
        out[:, present] = np.minimum.reduceat(cs, self._starts, axis=1)
        # the best hypothesis of each class (flat index for the live view)
        j_best = np.empty((B, len(present)), dtype=int)
        for i, (a, b) in enumerate(zip(self._starts, list(self._starts[1:]) + [len(order)])):
            j_best[:, i] = order[a + cs[:, a:b].argmin(axis=1)]
        arg[:, present] = np.take_along_axis(s_best, j_best, axis=1) * J + j_best
        return out, arg
