"""`python bench/temperature_curve.py`: the softmax temperature of recognition by synthesis as a
function of the prefix observed (issue 23, confidence), measured against one flat temperature on
the SAME models, calibration data and queries, in one run.

Per case (a trained model, its training data, queries): the default `cernet infer` settings, at the
velocity weight its default calibration fits (the same for every fit); the
per-demo class vectors fitted once; the query costs computed once (``synthesis_batch``); then each
temperature fit (``CalibrationFit``) on the same training takes:

* ``flat``: one temperature, NLL at 25/50/75/100 %;
* ``grid``: one temperature per 10 %, 20 %, ..., 100 %;
* ``power``: a n^b over the same grid (a, b by the NLL over every grid step at once);

each with ``all`` the takes augmented (``flat-all`` is what ``calibrate`` fitted before) or only a
class's ``lone`` take (``CalibrationFit.takes``, the default: a take of a class with other takes is
scored as it is, without its own hypothesis); and, as a bound, not a method, ``oracle-flat`` /
``oracle-grid`` fitted on the queries' own costs.  The queries' p(class | prefix) is scored at
25/50/75/100 %: accuracy, ECE (15 bins), AUROC of the top probability (correct vs not), mean confidence.  The model is only read (nothing is saved beside
it).  Cases: ``name=MODEL,TRAIN,QUERIES`` with QUERIES a dataset file or ``sim:N`` (the simulated
person draws every class N times, variation human, seed 0)::

    python bench/temperature_curve.py --case pbd3=runs/pbd3/model,runs/pbd3/train.npz,runs/pbd3/query.npz \\
        --case sim=runs/sim/model,runs/sim/train.npz,sim:5 --json temperature.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

FRACTIONS = (0.25, 0.5, 0.75, 1.0)


def fits():
    from cernet_cli.inference.calibration import CalibrationFit

    return {
        "flat-all": CalibrationFit(kind="flat", fractions=FRACTIONS, takes="all"),  # before: calibrate's old fit
        "grid-all": CalibrationFit(kind="grid", takes="all"),
        "power-all": CalibrationFit(kind="power", takes="all"),
        # a take of a class with other takes as it is (scored without its own hypothesis it is
        # already a new take to them), augmented copies only of a class's only take
        "flat-lone": CalibrationFit(kind="flat", fractions=FRACTIONS),
        "grid-lone": CalibrationFit(kind="grid"),
        "power-lone": CalibrationFit(kind="power"),
    }


def default_cfg(mem):
    """The InferConfig of a bare `cernet infer --model M` (the command's own option defaults)."""
    from cernet_cli.cli.infer import Settings, _config, _Defaults, infer

    return _config(_Defaults(infer), Settings.default, mem.net.n_layers, 0)


def queries(mem, train, spec: str):
    from cernet_cli.data.dataset import load_dataset

    if spec.startswith("sim:"):
        from cernet_cli.experiments.recognise import simulated_trials
        from cernet_cli.robot.registry import make_backend

        labels = [c for c in mem.classes for _ in range(int(spec[4:]))]
        t = simulated_trials(mem, train, labels, make_backend("sim"), "human", seed=0)
        return t.observed, t.labels
    q = load_dataset(spec)
    keep = [i for i, l in enumerate(q.labels) if l in mem.classes]
    return q.trajectories[keep].astype(np.float64), [q.labels[i] for i in keep]


def run_case(name: str, model: str, train_path: str, query_spec: str) -> dict:
    from dataclasses import replace

    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.inference.calibration import CalibrationFit, calibrate
    from cernet_cli.inference.recognisers import synthesis_batch
    from cernet_cli.inference.temperature import fit_temperature_curve, probabilities, temperature_curve
    from cernet_cli.metrics.calibration import by_fraction
    from cernet_cli.model.memory import load_model

    mem = load_model(model)
    cfg = default_cfg(mem)
    train = load_dataset(train_path)
    keep = [i for i, l in enumerate(train.labels) if l in mem.classes]
    x, labels = train.trajectories[keep].astype(np.float64), [train.labels[i] for i in keep]
    obs, qlabels = queries(mem, train, query_spec)
    truth = np.array(mem.class_ids(qlabels))
    t0 = time.perf_counter()
    # every fit at the velocity weight the default calibration picks, so the query costs are one set
    default = calibrate(mem, x, labels, cfg, demo_C=mem.take_codes(labels))
    cfg, demo_C = replace(cfg, velocity_weight=default.velocity_weight), default.demo_C
    out = {"case": name, "model": model, "train": train_path, "queries": query_spec, "n_queries": len(truth)}
    out["velocity_weight"] = default.velocity_weight
    costs, rows = None, {}
    for kind, fit in fits().items():
        tc = time.perf_counter()
        cal = calibrate(mem, x, labels, cfg, fit=fit, demo_C=demo_C)
        demo_C = cal.demo_C
        if costs is None:  # the query costs, once, with the first calibration's hypotheses (the same for all)
            res = synthesis_batch(mem, obs, cfg, cal)
            costs = res.cost_history.astype(np.float64)
            assert np.allclose(
                probabilities(costs, temperature_curve(cfg, cal).per_step(costs.shape[1])[None, :, None]),
                res.C_history,
                atol=1e-4,
            )
        p = probabilities(costs, temperature_curve(cfg, cal).per_step(costs.shape[1])[None, :, None])
        rows[kind] = {
            "curve": cal.temperature_curve.to_json(cal.steps),
            "calibrate_s": round(time.perf_counter() - tc, 1),
            "by_fraction": [
                {k: r[k] for k in ("fraction", "accuracy", "ece", "auroc", "mean_confidence", "brier")}
                for r in by_fraction(p, truth, FRACTIONS)
            ],
        }
    for kind in ("flat", "grid"):  # not a method: fitted on the queries themselves (the best a curve of that kind can do)
        steps = CalibrationFit(kind=kind).steps(mem.steps)
        curve = fit_temperature_curve(costs[:, [n - 1 for n in steps]], truth, steps, kind)
        p = probabilities(costs, curve.per_step(costs.shape[1])[None, :, None])
        rows[f"oracle-{kind}"] = {
            "curve": curve.to_json(mem.steps),
            "by_fraction": [
                {k: r[k] for k in ("fraction", "accuracy", "ece", "auroc", "mean_confidence", "brier")}
                for r in by_fraction(p, truth, FRACTIONS)
            ],
        }
    out["fits"] = rows
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    out["hypotheses"] = res.hypotheses
    return out


def fmt(v) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def table(results: list[dict]) -> str:
    lines = ["| case | fit | " + " | ".join(f"{f:.0%} acc / conf / ECE / AUROC" for f in FRACTIONS) + " |"]
    lines.append("|---|---|" + "---|" * len(FRACTIONS))
    for r in results:
        for kind, row in r["fits"].items():
            cells = [
                f"{b['accuracy']:.2f} / {b['mean_confidence']:.2f} / {fmt(b['ece'])} / {fmt(b['auroc'])}"
                for b in row["by_fraction"]
            ]
            lines.append(f"| {r['case']} (n={r['n_queries']}) | {kind} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_cases(doc: str, run_case, table, report=None) -> None:
    """The command line of a bench over cases ``--case name=MODEL,TRAIN,QUERIES`` (repeated) and
    ``--json``: ``run_case(name, model, train, queries)`` each, ``report(result)`` after each, the
    results written as they come, then ``table(results)`` printed."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--case", action="append", required=True, help="name=MODEL,TRAIN,QUERIES (QUERIES: a file or sim:N)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    from cernet_cli.compute import apply_threads

    apply_threads(0)
    results = []
    for c in a.case:
        name, rest = c.split("=", 1)
        model, train, q = rest.split(",")
        print(f"[{name}] {model} (train {train}, queries {q})", flush=True)
        results.append(run_case(name, model, train, q))
        if report is not None:
            report(results[-1])
        if a.json is not None:
            a.json.write_text(json.dumps(results, indent=1))
    print(table(results))


def main() -> None:
    def report(result):
        for kind, row in result["fits"].items():
            print(f"  {kind:<6} temperature {row['curve']}", flush=True)

    run_cases(__doc__, run_case, table, report)


if __name__ == "__main__":
    main()
