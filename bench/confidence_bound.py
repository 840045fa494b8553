"""`python bench/confidence_bound.py`: how well can ANY function of the class costs rank right
above wrong (AUROC) at 25 / 50 % observed?  Issue 23 asks AUROC >= 0.85 there; a temperature
cannot change a ranking, so this measures what a different confidence could gain, on the SAME
models, calibration and queries as a bare `cernet infer`.

Per case (a trained model, its training data, queries), at each fraction, AUROC of:

* ``p(top)``: what `cernet infer` reports (the default calibration's temperature curve);
* ``calib-fit``: a logistic model of "the top class is right" on features of the class costs
  (the log of the three lowest, their log-ratios to the lowest), fitted on the calibration takes
  `cernet infer` fits its temperature on (a method: it needs no new data);
* ``cv-costs``: the same family, plus the two lowest costs 2, 5 and 10 steps before and whether the
  top class led then, fitted on the queries themselves, 10-fold cross-validated (a bound for a
  confidence learnt from labelled takes of this person, not a method);
* ``cv-costs+class``: that, plus the predicted class (it learns which letters this person's
  prefixes confuse, from their own labelled takes).

Logistic regression by scipy.optimize (L2, the strength picked as the best of four: optimistic
for the bounds); scikit-learn is not a dependency.  Cases ``name=MODEL,TRAIN,QUERIES`` as in
bench/temperature_curve.py (QUERIES a dataset file or ``sim:N``)::

    python bench/confidence_bound.py --case pbd1=runs/pbd1/model,runs/pbd1/train.npz,runs/pbd1/query.npz \\
        --case builtin=runs/builtin/model,builtin,sim:10 --json bound.json
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from temperature_curve import default_cfg, queries, run_cases  # noqa: E402

from cernet_cli.metrics.calibration import auroc  # noqa: E402

FRACTIONS = (0.25, 0.5)
STRENGTHS = (0.1, 1.0, 10.0, 100.0)


def fit_logistic(X: np.ndarray, y: np.ndarray, lam: float):
    """Weights of an L2 logistic regression on standardised X; returns a scorer of new rows."""
    from scipy.optimize import minimize

    mu, sd = X.mean(0), X.std(0) + 1e-9
    Z = np.c_[(X - mu) / sd, np.ones(len(X))]

    def nll(w):
        s = Z @ w
        loss = np.logaddexp(0, -s) @ y + np.logaddexp(0, s) @ (1 - y) + lam * w[:-1] @ w[:-1]
        return loss, Z.T @ (1 / (1 + np.exp(-s)) - y) + 2 * lam * np.r_[w[:-1], 0]

    w = minimize(nll, np.zeros(Z.shape[1]), jac=True, method="L-BFGS-B").x
    return lambda Xn: np.c_[(Xn - mu) / sd, np.ones(len(Xn))] @ w


def cross_validated(X: np.ndarray, y: np.ndarray, lam: float, folds: int = 10, repeats: int = 3) -> np.ndarray:
    """Out-of-fold scores, averaged over ``repeats`` seeded fold draws."""
    out = np.zeros(len(y))
    for r in range(repeats):
        idx = np.random.default_rng(r).permutation(len(y))
        for k in range(folds):
            te = idx[k::folds]
            tr = np.setdiff1d(idx, te)
            out[te] += fit_logistic(X[tr], y[tr], lam)(X[te]) / repeats
    return out


def cost_features(C: np.ndarray, t: int, history: bool) -> np.ndarray:
    """Features of the class costs C (N, T, K) at step t (module docstring)."""
    lo = np.log(np.sort(C[:, t], 1)[:, :3] + 1e-12)
    X = [lo, lo[:, 1:] - lo[:, :1]]
    if history:
        pred = C[:, t].argmin(1)
        for d in (2, 5, 10):
            X.append(np.log(np.sort(C[:, max(0, t - d)], 1)[:, :2] + 1e-12))
            X.append((C[:, max(0, t - d)].argmin(1) == pred)[:, None].astype(float))
    return np.concatenate(X, 1)


def best_cv(X: np.ndarray, ok: np.ndarray):
    """The best out-of-fold AUROC over the strengths (optimistic: a bound)."""
    scores = [auroc(cross_validated(X, ok.astype(float), lam), ok) for lam in STRENGTHS]
    return None if any(s is None for s in scores) else max(scores)


def run_case(name: str, model: str, train_path: str, query_spec: str) -> dict:
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.inference import calibration as Cal
    from cernet_cli.inference import recognisers as Rec
    from cernet_cli.inference import temperature as Temp
    from cernet_cli.model.memory import load_model

    t0 = time.perf_counter()
    mem = load_model(model)
    cfg = default_cfg(mem)
    train = load_dataset(train_path)
    keep = [i for i, lab in enumerate(train.labels) if lab in mem.classes]
    x, labels = train.trajectories[keep].astype(np.float64), [train.labels[i] for i in keep]
    cal, why = Cal.find_calibration(mem, cfg, save=False)  # what `cernet infer` uses (its stored calibration, if any)
    if cal is None:
        raise SystemExit(f"[{name}] no calibration for {model}: {why}")
    obs, qlabels = queries(mem, train, query_spec)
    truth = np.array(mem.class_ids(qlabels))
    Cq = Rec.synthesis_batch(mem, obs, cfg, cal).cost_history.astype(np.float64)
    tau = Temp.temperature_curve(cfg, cal).per_step(Cq.shape[1])
    _, Cc, ct = Cal.calibration_costs(mem, cfg, cal, x, np.array(mem.class_ids(labels)), Cal.CalibrationFit())
    Cc = Cc.astype(np.float64)
    rows = []
    for frac in FRACTIONS:
        tq, tc = int(round(frac * Cq.shape[1])) - 1, int(round(frac * Cc.shape[1])) - 1
        ok, okc = Cq[:, tq].argmin(1) == truth, Cc[:, tc].argmin(1) == ct
        row = {"fraction": frac, "top1": float(ok.mean()), "calibration_top1": float(okc.mean()), "n_errors": int((~ok).sum())}
        row["p(top)"] = auroc(Temp.probabilities(Cq[:, tq], tau[tq]).max(1), ok)
        Xc, Xq = cost_features(Cc, tc, False), cost_features(Cq, tq, False)
        row["calib-fit"] = None if okc.all() or not okc.any() else auroc(fit_logistic(Xc, okc.astype(float), 1.0)(Xq), ok)
        Xh = cost_features(Cq, tq, True)
        row["cv-costs"] = best_cv(Xh, ok)
        row["cv-costs+class"] = best_cv(np.c_[Xh, np.eye(Cq.shape[2])[Cq[:, tq].argmin(1)]], ok)
        rows.append(row)
    return {
        "case": name,
        "model": model,
        "queries": query_spec,
        "n_queries": len(truth),
        "by_fraction": rows,
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def table(results: list[dict]) -> str:
    keys = ("p(top)", "calib-fit", "cv-costs", "cv-costs+class")
    lines = ["| case (queries) | observed | Top-1 (errors) | " + " | ".join(keys) + " |", "|---|---|---|" + "---|" * len(keys)]
    for r in results:
        for b in r["by_fraction"]:
            cells = ["n/a" if b[k] is None else f"{b[k]:.3f}" for k in keys]
            lines.append(
                f"| {r['case']} ({r['n_queries']}) | {b['fraction']:.0%} | {b['top1']:.2f} ({b['n_errors']}) | "
                + " | ".join(cells)
                + " |"
            )
    return "\n".join(lines)


def main() -> None:
    run_cases(__doc__, run_case, table)


if __name__ == "__main__":
    main()
