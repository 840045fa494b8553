"""Recovery after a disturbance: peak deviation, steps until back within tolerance, DTW after.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from cernet_cli.experiments.generate import Perturbation
from cernet_cli.metrics.dtw import dtw_score


# --- perturbation metrics -------------------------------------------------------------------
def recovery_metrics(perturbed: np.ndarray, unperturbed: np.ndarray, reference: np.ndarray,
                     p: Perturbation, tolerance: float = 0.005) -> dict:
    """Metrics of one letter: deviation = |perturbed - unperturbed| (m) of the measured paths."""
    dev = np.linalg.norm(perturbed - unperturbed, axis=-1)
    T = len(dev)
    after = dev[p.start:]
    peak = float(after.max()) if len(after) else 0.0
    peak_step = int(p.start + after.argmax()) if len(after) else p.start
    # steps after the last disturbed step until it is (and stays) within tolerance
    out_of_tol = np.nonzero(dev[p.end + 1:] > tolerance)[0]
    if len(out_of_tol) == 0:
        recovery = 0
    elif out_of_tol[-1] + p.end + 1 == T - 1:
        recovery = None                                     # still out at the end
    else:
        recovery = int(out_of_tol[-1] + 1)
    return {"peak_deviation": peak, "peak_step": peak_step, "recovery_steps": recovery,
            "deviation_at_end": float(dev[-1]),
            "dtw_after": dtw_score(perturbed[p.start:], reference[p.start:]),
            "dtw_after_unperturbed": dtw_score(unperturbed[p.start:], reference[p.start:]),
            "dtw": dtw_score(perturbed, reference)}


def summarize_recovery(per_letter: dict) -> dict:
    vals = list(per_letter.values())
    rec = [v["recovery_steps"] for v in vals]
    ok = [r for r in rec if r is not None]
    return {"peak_deviation_mean": float(np.mean([v["peak_deviation"] for v in vals])),
            "recovery_steps_mean": float(np.mean(ok)) if ok else None,
            "not_recovered": sum(r is None for r in rec),
            "dtw_after_mean": float(np.mean([v["dtw_after"] for v in vals])),
            "dtw_after_unperturbed_mean": float(np.mean([v["dtw_after_unperturbed"] for v in vals])),
            "dtw_mean": float(np.mean([v["dtw"] for v in vals]))}
