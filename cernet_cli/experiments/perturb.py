"""The perturbation experiment (paper Sec. 4.3): generate with a disturbance over steps 40-45,
beside the unperturbed run and open-loop playback, and measure the recovery.
"""

from __future__ import annotations

from cernet_cli.data.dataset import Dataset
from cernet_cli.data.truth import truth_array, truth_for
from cernet_cli.experiments.generate import LiveOptions, generate, live_options
from cernet_cli.metrics.dtw import dtw_table
from cernet_cli.metrics.recovery import Perturbation, recovery_metrics, summarize_recovery
from cernet_cli.robot.backend import Backend

# --- perturbation ---------------------------------------------------------------------------


def perturb(
    models: dict,
    backend: Backend,
    labels,
    perturbation: Perturbation,
    truth: Dataset | None = None,
    tolerance: float = 0.005,
    open_loop: bool = True,
    options: LiveOptions | None = None,
) -> dict:
    """Side by side: each model in closed loop (and the first one open loop), unperturbed and
    perturbed, on the same backend.  ``models`` is {name: MotorMemory}, the first being the main.
    ``options`` (a ``LiveOptions``; None: its defaults: ``limits``, ``realtime``, ``on_run(mode,
    perturbed)`` before each run, ``on_step``, ``future_horizon``, ...) go to every run.
    Returns {"modes": {mode: {"per_letter": ..., "summary": ...}}, "runs": {mode: (clean, pert)}}.
    """
    o = live_options(options)
    labels = list(labels)
    names = list(models)
    short = [n for n in names if perturbation.end >= models[n].steps - 1]
    if short:  # the recovery after the disturbance must be measurable
        raise ValueError(
            f"perturbation steps {perturbation.start}-{perturbation.end}: {short[0]} has "
            f"{models[short[0]].steps}-step letters; the disturbance must end before the last step"
        )
    modes = [(n, models[n], True) for n in names]
    if open_loop:
        modes.insert(1, ("open_loop", models[names[0]], False))
    main = models[names[0]]
    ref = truth if truth is not None else truth_for(main)
    out = {"perturbation": perturbation.to_dict(), "tolerance": tolerance, "modes": {}, "runs": {}}
    for mode, mem, closed in modes:
        runs = []
        for pert in (None, perturbation):
            if o.on_run is not None:
                o.on_run(mode, pert is not None)
            g = generate(mem, backend, labels, closed_loop=closed, perturbation=pert, options=o)
            runs.append(g)
            if g.interrupted:
                raise KeyboardInterrupt
        clean, pert = runs
        R = truth_array(ref, labels, clean.observed.shape[1])
        per = {
            l: recovery_metrics(pert.observed[i], clean.observed[i], R[i], perturbation, tolerance) for i, l in enumerate(labels)
        }
        out["modes"][mode] = {
            "closed_loop": closed,
            "per_letter": per,
            "summary": summarize_recovery(per),
            "dtw_unperturbed": dtw_table(clean.observed, R, labels)["mean"],
        }
        out["runs"][mode] = (clean, pert)
    return out
