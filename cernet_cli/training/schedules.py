"""Schedules of training hyper-parameters over epochs: the learning rate and the posterior feedback.

Pure functions of the (0-based) epoch; ``train()`` calls them once per epoch, before the update.

Learning rate (``lr_at``), with ``base`` the ``--lr`` and ``W`` the warm-up epochs:
  constant   base at every epoch (the default; ``warmup`` is ignored).
  cosine     linear warm-up base*(e+1)/W for e < W, then half a cosine from base down to 0:
             base * 0.5 * (1 + cos(pi * (e - W) / (epochs - W))) (0 would be one epoch past the end).
  onecycle   linear rise from base/25 at epoch 0 to base at epoch W (W = 0: 30% of the epochs,
             as torch's OneCycleLR), then half a cosine down to base * 1e-4 at the last epoch.
  hold       base until epoch H, then half a cosine from base down to 0 over the epochs left:
             base * 0.5 * (1 + cos(pi * (e - H) / (epochs - H))).  H = round(``hold`` * epochs);
             ``EpochSchedule`` holds until the posterior feedback reaches 0 (``alpha_decay``; half
             the epochs without it), so the open-loop epochs are the ones whose rate falls.

Posterior feedback (``alpha_scale_at``): the released code's schedule (training/rules/release.py, alpha_x
falls linearly to 0 at epoch 8,000 of 10,000, i.e. ``decay`` = 0.8). Every layer's alpha is
multiplied by 1 - e / E0, 0 from E0 = round(decay * epochs) on (as the release rule); ``decay`` None (or 0) leaves alpha as it is.
With the bottom alpha at 0 no error reaches any layer, so scaling all layers equals the
released code's scaling of alpha_x alone; the loss of those epochs is the open-loop loss.
"""

from __future__ import annotations

import math

# The released code: alpha_x = 0.01 falls linearly to 0 at epoch 8,000 of 10,000, i.e. at
# 80 % of the run.  A run of another length keeps that shape: 0 at round(0.8 * epochs).
ALPHA_DECAY_END = 0.8


def decay_end_epoch(epochs: int, fraction: float = ALPHA_DECAY_END) -> int:
    """The epoch at which a linear decay over ``fraction`` of an ``epochs``-long run reaches 0."""
    return max(1, int(round(fraction * int(epochs))))


def linear_decay(epoch: int, start: float, end_epoch: int) -> float:
    """``start`` at epoch 0, falling linearly to 0 at ``end_epoch`` and 0 after it."""
    return float(start) * max(0.0, 1.0 - int(epoch) / int(end_epoch))


def alpha_x_at(epoch: int, epochs: int, alpha_x: float = 0.01, decay: bool = True, fraction: float = ALPHA_DECAY_END) -> float:
    """alpha_x of epoch ``epoch`` (0-based) in a run of ``epochs`` epochs (constant if not ``decay``)."""
    if not decay:
        return float(alpha_x)
    return linear_decay(epoch, alpha_x, decay_end_epoch(epochs, fraction))


KINDS = ("constant", "cosine", "onecycle", "hold")
HOLD = 0.5  # hold: the fraction of the epochs at the full rate when no feedback decay says otherwise
ONECYCLE_DIV = 25.0  # onecycle starts at base / 25
ONECYCLE_FINAL = 1e-4  # ... and ends at base * 1e-4
ONECYCLE_PCT = 0.3  # its rise when warmup = 0: the first 30% of the epochs


def _cos(frac: float) -> float:
    """1 at frac = 0 falling along half a cosine to 0 at frac = 1."""
    return 0.5 * (1.0 + math.cos(math.pi * min(max(frac, 0.0), 1.0)))


def lr_at(epoch: int, epochs: int, base: float, kind: str = "constant", warmup: int = 0, hold: float = HOLD) -> float:
    """The learning rate of (0-based) ``epoch`` of ``epochs`` (see the module docstring)."""
    if kind not in KINDS:
        raise ValueError(f"schedule must be one of {', '.join(KINDS)}, not {kind!r}")
    if warmup < 0 or epochs < 1:
        raise ValueError(f"need warmup >= 0 and epochs >= 1 (got warmup {warmup}, epochs {epochs})")
    if kind == "constant":
        return float(base)
    if kind == "hold":
        h = decay_end_epoch(epochs, hold) if hold > 0 else 0
        return float(base) if epoch < h else base * _cos((epoch - h) / max(epochs - h, 1))
    if kind == "cosine":
        if epoch < warmup:
            return base * (epoch + 1) / warmup
        return base * _cos((epoch - warmup) / max(epochs - warmup, 1))
    w = warmup or max(1, round(ONECYCLE_PCT * epochs))
    lo = base / ONECYCLE_DIV
    if epoch < w:
        return lo + (base - lo) * epoch / w
    end = base * ONECYCLE_FINAL
    return end + (base - end) * _cos((epoch - w) / max(epochs - w - 1, 1))


def alpha_scale_at(epoch: int, epochs: int, decay: float | None = None) -> float:
    """The factor on every layer's alpha at (0-based) ``epoch``: the release rule's linear decay, 1 to 0."""
    if not decay:
        return 1.0
    if not 0 < decay <= 1:
        raise ValueError(f"alpha decay must be a fraction of the epochs in (0, 1], got {decay}")
    return linear_decay(epoch, 1.0, decay_end_epoch(epochs, decay))


class EpochSchedule:
    """Applies both schedules to an optimizer and a network, once per epoch (used by ``train()``)."""

    def __init__(
        self, opt, net, epochs: int, base: float, kind: str = "constant", warmup: int = 0, alpha_decay: float | None = None
    ):
        lr_at(0, epochs, base, kind, warmup), alpha_scale_at(0, epochs, alpha_decay)  # bad options: fail now
        self.hold = alpha_decay or HOLD  # hold: the full rate until the feedback is 0
        self.opt, self.net, self.epochs, self.base = opt, net, epochs, base
        self.kind, self.warmup, self.alpha_decay = kind, warmup, alpha_decay
        self.alpha0 = net.alpha.detach().clone()

    def __call__(self, epoch: int) -> None:
        lr = lr_at(epoch, self.epochs, self.base, self.kind, self.warmup, self.hold)
        for g in self.opt.param_groups:
            g["lr"] = lr
        self.net.alpha.copy_(self.alpha0 * alpha_scale_at(epoch, self.epochs, self.alpha_decay))

    def to_dict(self) -> dict:
        return {"schedule": self.kind, "warmup": self.warmup, "alpha_decay": self.alpha_decay}
