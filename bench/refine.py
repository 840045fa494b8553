"""Recognition by synthesis with and without the online C refinement (inference/refine.py), on
the same queries, beside DTW-1NN.

Per protocol (bench/recognition.py's: ``pbd3``/``pbd1``/``pbd5`` PbDlib k-shot, ``sim-human``/
``sim-high`` the simulated person writing the training letters): Top-1 at 25/50/75/100 %
observed for synthesis with the default settings (refinement off), then for each refinement
setting of ``--settings`` (``STEPS:TOP:PRIOR``, comma-separated), DTW-1NN (prefix) over every
training demonstration; how many queries the refinement turned right -> wrong and wrong -> right;
the median ratio refined / stored cost of the true class at 100 %; live step time (one trial,
``SynthesisRecogniser``).  Top-1 does not depend on the temperature, so every row uses the
calibration of the default settings (per-demo class vectors and temperature, stored beside the
checkpoint); the confidence with refinement would need its own calibration (``cernet infer
--refine N`` fits it).

    python bench/refine.py --protocols pbd3,sim-human --model pbd3=runs/pbd3_E --model sim=runs/sim_E \\
        --settings 1:3:0.01,2:3:0.001 --json refine.json --figures docs
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from cernet_cli.files import write_json

sys.path.insert(0, str(Path(__file__).resolve().parent))
from recognition import FRACTIONS, live_step_ms, protocol_data  # noqa: E402


def setting(s: str) -> dict:
    steps, top, prior = s.split(":")
    return {"refine": int(steps), "refine_top": int(top), "refine_prior": float(prior)}


def queries(name, a, train, mem):
    from cernet_cli.experiments.recognise import simulated_trials
    from cernet_cli.robot.registry import make_backend

    _, obs, labels, desc = protocol_data(name, a.trials, a.seed)
    if obs is None:
        labels = [c for c in mem.classes for _ in range(a.trials)]
        obs = simulated_trials(mem, train.first_per_class(), labels, make_backend("sim"), name[4:], seed=a.seed).observed
    idx = np.arange(0, len(labels), a.every)
    return np.asarray(obs)[idx], [labels[i] for i in idx], desc


def run_protocol(name: str, a) -> dict:
    from cernet_cli.baselines.dtw_nn import evaluate as dtw_eval
    from cernet_cli.inference.calibration import calibration_for
    from cernet_cli.inference.config import InferConfig
    from cernet_cli.inference.recognisers import synthesis_batch
    from cernet_cli.metrics.recognition import accuracy_vs_fraction
    from cernet_cli.model.memory import load_model

    given = dict(m.split("=", 1) for m in a.model)
    key = "sim" if name.startswith("sim-") else name
    mem = load_model(given[key])
    train, _, _, _ = protocol_data(name, a.trials, a.seed)
    obs, labels, desc = queries(name, a, train, mem)
    truth = np.array(mem.class_ids(labels))
    base_cfg = InferConfig()
    cal = calibration_for(mem, base_cfg, train)
    T = obs.shape[1]
    at = [max(1, int(round(f * T))) - 1 for f in FRACTIONS]
    rows, hist = {}, {}
    for label, kw in [("synthesis", {})] + [(f"refine {s}", setting(s)) for s in a.settings.split(",") if s]:
        cfg = InferConfig(**kw)
        res = synthesis_batch(mem, obs, cfg, cal)
        hist[label] = res
        rows[label] = {
            "config": kw,
            "top1": [r["top1"] for r in accuracy_vs_fraction(res.C_history, truth, FRACTIONS)],
            "wall_s": res.wall_s,
            "hypotheses": res.hypotheses,
        }
        if kw:
            b, r = hist["synthesis"], res
            ok_b = b.C_history[:, at].argmax(-1) == truth[:, None]
            ok_r = r.C_history[:, at].argmax(-1) == truth[:, None]
            rows[label]["right_to_wrong"] = (ok_b & ~ok_r).sum(0).tolist()
            rows[label]["wrong_to_right"] = (~ok_b & ok_r).sum(0).tolist()
            ratio = r.cost_history[np.arange(len(truth)), -1, truth] / b.cost_history[np.arange(len(truth)), -1, truth]
            rows[label]["true_cost_ratio_median_100"] = float(np.median(ratio))
            rows[label]["live"] = live_step_ms(mem, cfg, cal, obs[0])
        print(
            f"[{name}] {label:<28} Top-1 "
            + " ".join(f"{v:.3f}" for v in rows[label]["top1"])
            + f"  ({res.wall_s:.0f} s)"
            + (
                f"  right->wrong {rows[label]['right_to_wrong']} wrong->right "
                f"{rows[label]['wrong_to_right']}  true-class cost ratio "
                f"{rows[label]['true_cost_ratio_median_100']:.3f}"
                if kw
                else ""
            ),
            flush=True,
        )
    x, lab = train.trajectories.astype(np.float64), list(train.labels)
    dtw = dtw_eval(obs, np.array(labels), x, lab, FRACTIONS, "prefix")
    rows["DTW-1NN prefix"] = {"top1": [r["top1"] for r in dtw]}
    print(f"[{name}] {'DTW-1NN prefix':<28} Top-1 " + " ".join(f"{r['top1']:.3f}" for r in dtw), flush=True)
    rows["synthesis"]["live"] = live_step_ms(mem, base_cfg, cal, obs[0])
    out = {
        "protocol": desc,
        "queries": len(labels),
        "every": a.every,
        "model": given[key],
        "rows": rows,
        "load_avg": os.getloadavg(),
    }
    if a.figures:
        out["figure"] = figure(Path(a.figures), name, desc, hist, truth, dtw)
    return out


def figure(folder: Path, name: str, desc: str, hist: dict, truth, dtw) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for label, res in hist.items():
        T = res.C_history.shape[1]
        ax.plot(np.arange(1, T + 1) / T, (res.C_history.argmax(-1) == truth[:, None]).mean(0), label=f"CERNet {label}")
    ax.plot(FRACTIONS, [r["top1"] for r in dtw], "ko--", label="DTW-1NN prefix")
    ax.set_xlabel("fraction of the trajectory observed")
    ax.set_ylabel("Top-1")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{desc}: C refinement on and off")
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = folder / f"refine_{name}_accuracy.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return str(p)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--protocols", default="pbd3,sim-human")
    ap.add_argument("--model", action="append", default=[], help="NAME=DIR (NAME: sim, pbd1, pbd3, pbd5), required")
    ap.add_argument("--settings", default="1:3:0.01", help="refinement settings STEPS:TOP:PRIOR, comma-separated")
    ap.add_argument("--trials", type=int, default=10, help="sim: trials per letter")
    ap.add_argument("--every", type=int, default=1, help="every k-th query only (the same for every row)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--figures", default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    out = {"fractions": list(FRACTIONS), "protocols": {}}
    for name in a.protocols.split(","):
        t0 = time.perf_counter()
        out["protocols"][name] = run_protocol(name, a)
        print(f"[{name}] {time.perf_counter() - t0:.0f} s", flush=True)
        write_json(a.json, out)


if __name__ == "__main__":
    main()
