"""Memory fidelity of a trained model on its training data (``metrics.fidelity``): what
`cernet train` and `cernet evaluate` report.

Each training take is regenerated open loop from the zero state with that take's class vector,
the vector recognition by synthesis uses for it (``inference.hypotheses``): with several takes of
a class, the take's class vector learnt in training (``train(take_codes=True)``, the default with
several takes), else one fitted per take (``fit_demo_C``, the recogniser's 300 Adam steps from the
class's one-hot; the weights stay fixed); with one take per class, the class's one-hot.

    fid = model_fidelity(load_model("runs/x"), load_dataset("data.npz"))
    fid["ratio"], fid["against"]
"""

from __future__ import annotations

import numpy as np

from cernet_cli.data.dataset import Dataset

DEMO_C_ITERS = 300  # as inference.calibration.calibrate
LEARNT = "per take (learnt in training)"  # fid["class_vectors"] of a model that learnt a vector per take


def model_fidelity(mem, ds: Dataset, demo_C: np.ndarray | None = None, iters: int = DEMO_C_ITERS) -> dict:
    """The fidelity ratio of ``mem`` on the takes of ``ds`` whose class it knows.  ``demo_C``
    (N, K): the per-take class vectors already fitted (e.g. a stored calibration's)."""
    from cernet_cli.inference.hypotheses import fit_demo_C, generate
    from cernet_cli.metrics.fidelity import fidelity_ratio

    keep = [i for i, l in enumerate(ds.labels) if l in mem.classes]
    if len(keep) < 2:
        raise ValueError("the fidelity ratio needs at least two takes of classes the model knows")
    x = np.asarray(ds.trajectories[keep], dtype=np.float64)
    labels = [ds.labels[i] for i in keep]
    cls = np.array(mem.class_ids(labels))
    per_take = len(set(labels)) < len(labels)
    onehot = np.eye(len(mem.classes))[cls]
    fitted = f"per take (fitted, {iters} Adam steps)"
    if not per_take:
        C, how = onehot, "one-hot per class"
    elif demo_C is not None and len(demo_C) == len(x):
        C, how = demo_C, fitted
    elif (learnt := mem.take_codes(labels)) is not None:
        C, how = learnt, LEARNT
    else:
        C, how = fit_demo_C(mem, mem.to_norm(x), cls, iters), fitted
    out = fidelity_ratio(mem.from_norm(generate(mem, C, x.shape[1])), x, labels)
    out["class_vectors"] = how
    if per_take:  # the class's one-hot alone: what a one-hot recogniser regenerates
        oh = fidelity_ratio(mem.from_norm(generate(mem, onehot, x.shape[1])), x, labels)
        out["ratio_onehot"] = oh["ratio"]
    return out


def yardstick(fid: dict) -> str:
    """``; each class's mean take would score 0.78`` where the fidelity has that yardstick, else ``""``."""
    m = fid.get("ratio_class_mean")
    return f"; each class's mean take would score {m:.2f}" if m is not None else ""


def describe(fid: dict) -> str:
    """One line: ``memory fidelity 0.42 (median DTW regeneration 0.031 / nearest other take 0.074 x1e-1, ...)``."""
    oh = (f"; one-hot {fid['ratio_onehot']:.2f}" if "ratio_onehot" in fid else "") + yardstick(fid)
    return (
        f"memory fidelity {fid['ratio']:.2f} (median DTW x1e-1: regeneration {fid['regeneration_median'] * 10:.3f}"
        f" / {fid['spread_median'] * 10:.3f} to {fid['against']}; {fid['takes']} takes, "
        f"class vectors {fid['class_vectors']}{oh}; lower is better)"
    )
