"""A disturbance (``Perturbation``) and the recovery after it: peak deviation, steps until back
within tolerance, DTW after.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cernet_cli.constants import PERTURB_END, PERTURB_START
from cernet_cli.metrics.dtw import dtw_score

# --- what a disturbance is (generate applies it, the metrics and figures below score it) ------
AXES = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}


def parse_direction(direction) -> np.ndarray:
    """``x``, ``-y``, ``z`` or ``dx,dy,dz`` -> a unit vector."""
    if isinstance(direction, str):
        s = direction.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        key = s.lstrip("+-")
        if key in AXES:
            v = sign * np.array(AXES[key], dtype=float)
        else:
            try:
                v = np.array([float(p) for p in s.split(",")], dtype=float)
            except ValueError:
                raise ValueError(f"direction {direction!r}: use x, -y, z ... or three numbers 'dx,dy,dz'") from None
    else:
        v = np.asarray(direction, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or not np.any(v):
        raise ValueError(f"direction {direction!r} must be a non-zero 3-vector")
    v = v / np.abs(v).max()  # first to the unit box: the norm of 1e200 or 1e-200 neither overflows nor underflows
    return v / np.linalg.norm(v)


@dataclass
class Perturbation:
    kind: str = "push"  # "push" (move the arm) or "offset" (added to the observation)
    size: float = 0.03  # metres
    direction: np.ndarray | str = "x"
    start: int = PERTURB_START
    end: int = PERTURB_END  # inclusive

    def __post_init__(self):
        if self.kind not in ("push", "offset"):
            raise ValueError(f"perturbation kind must be 'push' or 'offset', not {self.kind!r}")
        if not (np.isfinite(self.size) and self.size >= 0):
            raise ValueError(f"perturbation size must be >= 0 m, got {self.size}")
        if not 0 <= self.start <= self.end:
            raise ValueError(f"perturbation steps must satisfy 0 <= start <= end, got {self.start}..{self.end}")
        self.direction = parse_direction(self.direction)

    @property
    def offset(self) -> np.ndarray:
        return self.size * self.direction

    def active(self, t: int) -> bool:
        return self.start <= t <= self.end

    def to_dict(self) -> dict:
        return {"kind": self.kind, "size": self.size, "direction": self.direction.tolist(), "start": self.start, "end": self.end}


# --- perturbation metrics -------------------------------------------------------------------
def recovery_metrics(
    perturbed: np.ndarray, unperturbed: np.ndarray, truth: np.ndarray, p: Perturbation, tolerance: float = 0.005
) -> dict:
    """Metrics of one letter: deviation = |perturbed - unperturbed| (m) of the measured paths."""
    dev = np.linalg.norm(perturbed - unperturbed, axis=-1)
    T = len(dev)
    after = dev[p.start :]
    peak = float(after.max()) if len(after) else 0.0
    peak_step = int(p.start + after.argmax()) if len(after) else p.start
    # steps after the last disturbed step until it is (and stays) within tolerance
    out_of_tol = np.nonzero(dev[p.end + 1 :] > tolerance)[0]
    if len(out_of_tol) == 0:
        recovery = 0
    elif out_of_tol[-1] + p.end + 1 == T - 1:
        recovery = None  # still out at the end
    else:
        recovery = int(out_of_tol[-1] + 1)
    return {
        "peak_deviation": peak,
        "peak_step": peak_step,
        "recovery_steps": recovery,
        "deviation_at_end": float(dev[-1]),
        "dtw_after": dtw_score(perturbed[p.start :], truth[p.start :]),
        "dtw_after_unperturbed": dtw_score(unperturbed[p.start :], truth[p.start :]),
        "dtw": dtw_score(perturbed, truth),
    }


def summarize_recovery(per_letter: dict) -> dict:
    vals = list(per_letter.values())
    rec = [v["recovery_steps"] for v in vals]
    ok = [r for r in rec if r is not None]
    return {
        "peak_deviation_mean": float(np.mean([v["peak_deviation"] for v in vals])),
        "recovery_steps_mean": float(np.mean(ok)) if ok else None,
        "not_recovered": sum(r is None for r in rec),
        "dtw_after_mean": float(np.mean([v["dtw_after"] for v in vals])),
        "dtw_after_unperturbed_mean": float(np.mean([v["dtw_after_unperturbed"] for v in vals])),
        "dtw_mean": float(np.mean([v["dtw"] for v in vals])),
    }
