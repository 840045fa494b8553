"""Recognition accuracy on the simulator's demonstrations, against the variation level.

The simulated person (cernet_backends.sim_world.demonstrate: timing warp, scale, offset, hand jitter,
measured through the simulated arm's joints) writes each training letter N times; the model
only observes.  For every variation level and every inference setting: Top-1/Top-2 accuracy,
accuracy at 25/50/75/100 % observed, the confidence statistics, and the DTW nearest-neighbour
peer on the same trials.

    python bench/infer_sim.py --model runs/F --trials 10 --levels none,low,human,high \
        --configs "sgd:0.025:zero,adam:0.05:open" --every 1 --json bench/results/infer_sim.json

A config is optimizer:alpha_c:regen[:restarts[:init[:param]]] (init noise | onehot, param raw | softmax).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import fractions, infer_config  # noqa: E402

from cernet_cli.files import write_json  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--trials", type=int, default=10, help="trials per letter")
    ap.add_argument("--levels", default="none,low,human,high")
    ap.add_argument("--configs", default="sgd:0.025:zero,adam:0.05:open")
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--iters", type=int, default=15)
    ap.add_argument("--window", type=int, default=50)
    ap.add_argument("--truth", default="auto")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default=None, help="folder to cache the simulated demonstrations")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)

    from cernet_backends.sim_world import demonstrate
    from cernet_cli.baselines.dtw_nn import evaluate as dtw_eval
    from cernet_cli.data.truth import truth_array, truth_for
    from cernet_cli.inference.reconstruction import infer_batch
    from cernet_cli.metrics.recognition import summarise
    from cernet_cli.model.memory import load_model

    mem = load_model(a.model)
    ref = truth_for(mem, a.truth)
    labels = [c for c in mem.classes for _ in range(a.trials)]
    truth = np.array(mem.class_ids(labels))
    R = truth_array(ref, labels, mem.steps)
    out = {"model": a.model, "trials": len(labels), "every": a.every, "iters": a.iters, "window": a.window, "levels": {}}
    for level in a.levels.split(","):
        cache = Path(a.cache) / f"sim_{level}_{a.trials}_{a.seed}.npy" if a.cache else None
        if cache is not None and cache.exists():
            obs = np.load(cache)
        else:
            t0 = time.perf_counter()
            obs = demonstrate(R, level, seed=a.seed)
            print(f"[{level}] simulated {len(labels)} demonstrations in {time.perf_counter() - t0:.1f} s", flush=True)
            if cache is not None:
                cache.parent.mkdir(parents=True, exist_ok=True)
                np.save(cache, obs)
        dev = float(np.sqrt(((obs - R) ** 2).sum(-1)).mean())
        row = {
            "mean_deviation_from_reference_m": dev,
            "dtw_nn": dtw_eval(obs, np.array(labels), ref.trajectories.astype(np.float64), list(ref.labels)),
        }
        print(f"[{level}] mean |obs - ref| {dev * 100:.1f} cm; DTW NN Top-1 " + fractions(row["dtw_nn"]), flush=True)
        for spec in a.configs.split(","):
            cfg = infer_config(spec, every=a.every, iters=a.iters, window=a.window, seed=a.seed)
            res = infer_batch(mem, obs, cfg)
            s = summarise(res.C_history, res.mse, truth, mem.classes)
            mw = s["confidence"]["mann_whitney_u"]
            row[spec] = {
                "top1": s["top1"],
                "top2": s["top2"],
                "accuracy_vs_fraction": s["accuracy_vs_fraction"],
                "confidence": s["confidence"],
                "wall_s": res.wall_s,
            }
            print(
                f"[{level}] {spec:22s} Top-1 {s['top1']:.3f} Top-2 {s['top2']:.3f}  vs observed "
                + fractions(s["accuracy_vs_fraction"])
                + f"  AUROC {s['confidence']['auroc_top1_correct'] or float('nan'):.2f}"
                f"  p(1v2) {mw['top1_vs_top2']['p'] or float('nan'):.2g} p(1vI) {mw['top1_vs_incorrect']['p'] or float('nan'):.2g}"
                f"  ({res.wall_s:.0f} s)",
                flush=True,
            )
        out["levels"][level] = row
    write_json(a.json, out)


if __name__ == "__main__":
    main()
