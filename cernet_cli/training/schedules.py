"""Schedules of training hyper-parameters over epochs."""

from __future__ import annotations

# The released code: alpha_x = 0.01 falls linearly to 0 at epoch 8,000 of 10,000, i.e. at
# 80 % of the run.  A run of another length keeps that shape: 0 at round(0.8 * epochs).
ALPHA_DECAY_END = 0.8


def decay_end_epoch(epochs: int, fraction: float = ALPHA_DECAY_END) -> int:
    """The epoch at which a linear decay over ``fraction`` of an ``epochs``-long run reaches 0."""
    return max(1, int(round(fraction * int(epochs))))


def linear_decay(epoch: int, start: float, end_epoch: int) -> float:
    """``start`` at epoch 0, falling linearly to 0 at ``end_epoch`` and 0 after it."""
    return float(start) * max(0.0, 1.0 - int(epoch) / int(end_epoch))


def alpha_x_at(epoch: int, epochs: int, alpha_x: float = 0.01, decay: bool = True,
               fraction: float = ALPHA_DECAY_END) -> float:
    """alpha_x of epoch ``epoch`` (0-based) in a run of ``epochs`` epochs (constant if not ``decay``)."""
    if not decay:
        return float(alpha_x)
    return linear_decay(epoch, alpha_x, decay_end_epoch(epochs, fraction))
