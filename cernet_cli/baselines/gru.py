"""A discriminative peer: a small GRU classifier trained on prefixes of the training demonstrations.

The upper bound of what a discriminative model gets from the same data as CERNet (issue 12,
"peers on the same trials"): one GRU layer (64 units) reads the trajectory step by step and a
linear head names the class at every step.

* Input per step: the position scaled like the model's data (one global min/max over the training
  demonstrations onto [-0.9, 0.9], ``model.checkpoint.Scaler``) and its velocity (the scaled
  step difference, times ``VELOCITY_GAIN`` so both are of similar size; zero at the first step).
* Training: every epoch sees the demonstrations and ``AUG_COPIES`` augmented copies of each
  (``data.augment`` at ``AUG_LEVEL``, seeded by ``seed`` and the epoch), each cut to a random
  prefix of 10..100 % of its length; the loss is the cross-entropy of the class at every step of
  the prefix (Adam, minibatches of ``batch``), each step weighted by 1 / P(a prefix reaches it):
  otherwise the end of a letter, reached only by the rare near-full prefixes, is barely trained
  and accuracy falls at 100 % observed.  Seeded: the same ``seed`` gives the same model.
* ``classify_prefixes(model, trials, fractions)``: Top-1 (and Top-2) at each fraction observed,
  the class at step round(f*T) of one pass over the whole trial (a GRU is causal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cernet_cli.metrics.recognition import FRACTIONS

HIDDEN = 64
VELOCITY_GAIN = 10.0
AUG_LEVEL = "human"
AUG_COPIES = 1
MIN_PREFIX = 0.1


@dataclass
class GRUPeer:
    """The trained classifier and what it needs to read a trial."""

    net: object  # GRUNet (torch.nn.Module)
    classes: list[str]
    lo: float  # scaler of the training demonstrations
    hi: float
    train_s: float = 0.0
    final_loss: float = float("nan")


def _net(n_in: int, n_classes: int, hidden: int):
    import torch

    class GRUNet(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.gru = torch.nn.GRU(n_in, hidden, batch_first=True)
            self.head = torch.nn.Linear(hidden, n_classes)

        def forward(self, x):  # (B, T, n_in) -> (B, T, K) logits
            return self.head(self.gru(x)[0])

    return GRUNet()


def features(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(B, T, D) metres -> (B, T, 2D): scaled position and scaled velocity."""
    from cernet_cli.model.checkpoint import Scaler

    p = Scaler(lo, hi).to_norm(np.asarray(x, dtype=np.float64))
    v = np.diff(p, axis=1, prepend=p[:, :1]) * VELOCITY_GAIN
    return np.concatenate([p, v], axis=-1).astype(np.float32)


def _epoch_batch(x: np.ndarray, y: np.ndarray, lo: float, hi: float, seed: int, epoch: int):
    """The demonstrations and their augmented copies, each with a random prefix length (mask)."""
    from cernet_cli.data.augment import augment

    xa = np.concatenate([x, augment(x, AUG_LEVEL, AUG_COPIES, seed=seed * 100003 + epoch)]) if AUG_COPIES else x
    ya = np.tile(y, 1 + AUG_COPIES) if AUG_COPIES else y
    T = x.shape[1]
    rng = np.random.default_rng(np.random.SeedSequence([seed, epoch]))
    n = rng.integers(max(1, int(MIN_PREFIX * T)), T + 1, size=len(xa))
    mask = np.arange(T)[None, :] < n[:, None]
    lo_n = max(1, int(MIN_PREFIX * T))
    seen = np.minimum(1.0, (T + 1 - np.maximum(np.arange(1, T + 1), lo_n)) / (T + 1 - lo_n))
    return features(xa, lo, hi), ya, mask, (1.0 / seen).astype(np.float32)


def fit_gru(
    trajectories, labels, seed: int = 0, epochs: int = 300, hidden: int = HIDDEN, lr: float = 1e-2, batch: int = 32
) -> GRUPeer:
    """Train the GRU on (B, T, D) demonstrations (metres) with their labels (repeats allowed)."""
    import time

    import torch

    x = np.asarray(trajectories, dtype=np.float64)
    classes = sorted(set(labels))
    y = np.array([classes.index(l) for l in labels])
    lo, hi = float(x.min()), float(x.max())
    torch.manual_seed(seed)
    net = _net(2 * x.shape[2], len(classes), hidden)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    t0 = time.perf_counter()
    loss = torch.tensor(float("nan"))
    for ep in range(int(epochs)):
        f, ya, mask, w = _epoch_batch(x, y, lo, hi, seed, ep)
        order = np.random.default_rng(np.random.SeedSequence([seed, ep, 1])).permutation(len(f))
        for b in np.array_split(order, max(1, len(f) // batch)):
            logits = net(torch.from_numpy(f[b]))
            target = torch.from_numpy(ya[b]).long()[:, None].expand(-1, f.shape[1])
            m = torch.from_numpy(mask[b])
            ce = torch.nn.functional.cross_entropy(logits[m], target[m], reduction="none")
            wt = torch.from_numpy(w)[None, :].expand(len(b), -1)[m]
            loss = (ce * wt).sum() / wt.sum()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
    net.eval()
    return GRUPeer(net, classes, lo, hi, time.perf_counter() - t0, float(loss.detach()))


def predict_history(model: GRUPeer, trials) -> np.ndarray:
    """(B, T, D) trials -> (B, T, K) class probabilities after each observed step."""
    import torch

    with torch.no_grad():
        logits = model.net(torch.from_numpy(features(trials, model.lo, model.hi)))
        return torch.softmax(logits, dim=-1).numpy().astype(np.float64)


def classify_prefixes(model: GRUPeer, trials, fractions=FRACTIONS, truth=None) -> list[dict]:
    """Top-1/Top-2 accuracy at each fraction observed; ``truth`` (labels or class indices) defaults
    to nothing known: then each row carries the predicted labels only."""
    p = predict_history(model, np.asarray(trials, dtype=np.float64))
    T = p.shape[1]
    if truth is not None:
        truth = np.array([model.classes.index(t) if isinstance(t, str) else int(t) for t in truth])
    out = []
    for f in fractions:
        t = max(1, int(round(f * T))) - 1
        order = np.argsort(-p[:, t], axis=-1)
        row = {"fraction": float(f), "step": t + 1, "pred": [model.classes[i] for i in order[:, 0]]}
        if truth is not None:
            row["top1"] = float(np.mean(order[:, 0] == truth))
            row["top2"] = float(np.mean((order[:, 0] == truth) | (order[:, 1] == truth)))
        out.append(row)
    return out
