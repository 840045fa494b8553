"""Recognition of real human handwriting (PbDlib 2Dletters), CERNet vs nearest-neighbour DTW.

Train on ONE demonstration per letter (the first of each file), placed on the table in the
Reachy frame (cernet_cli.data.pbdlib.import_pbdlib), then recognise every other demonstration at
25/50/75/100 % observed, side by side with the DTW NN peer (dtaidistance, prefix matching, the
same single template per letter).

    python bench/infer_pbdlib.py --preset E --epochs 1500 --configs "adam:0.1:zero:1:noise:softmax" \
        --json bench/results/infer_pbdlib.json
    python bench/infer_pbdlib.py --model runs/pbdlib_E ...      # reuse a trained model

A config is optimizer:alpha_c:regen[:restarts[:init[:param]]] as in bench/infer_sim.py.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import SHARED, fractions, infer_config  # noqa: E402

from cernet_cli.files import write_json  # noqa: E402

PBD = SHARED / "data" / "pbdlib_2Dletters"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(PBD))
    ap.add_argument("--model", default=None, help="trained run folder (else trained here)")
    ap.add_argument("--preset", default="E")
    ap.add_argument("--epochs", type=int, default=1500)
    ap.add_argument("--out", default="runs/pbdlib_model")
    ap.add_argument("--configs", default="adam:0.1:zero:1:noise:softmax")
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--iters", type=int, default=15)
    ap.add_argument("--max-per-letter", type=int, default=0, help="held-out demos per letter (0: all)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)

    from cernet_cli.baselines.dtw_nn import evaluate as dtw_eval
    from cernet_cli.data.dataset import Dataset
    from cernet_cli.data.pbdlib import import_pbdlib
    from cernet_cli.inference.reconstruction import infer_batch
    from cernet_cli.metrics.recognition import summarise
    from cernet_cli.model.memory import load_model
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    ds = import_pbdlib(a.data)
    train_ds = ds.first_per_class()
    first = {l: i for i, l in reversed(list(enumerate(ds.labels)))}
    test_idx = [i for i, l in enumerate(ds.labels) if first[l] != i]
    if a.max_per_letter:
        seen: dict[str, int] = {}
        keep = []
        for i in test_idx:
            l = ds.labels[i]
            if seen.get(l, 0) < a.max_per_letter:
                keep.append(i)
                seen[l] = seen.get(l, 0) + 1
        test_idx = keep
    obs = ds.trajectories[test_idx].astype(np.float64)
    labels = [ds.labels[i] for i in test_idx]
    if a.model:
        mem = load_model(a.model)
        train_info = {"model": a.model}
    else:
        t0 = time.perf_counter()
        r = train(
            TrainConfig(preset=a.preset, epochs=a.epochs),
            Dataset(train_ds.trajectories, train_ds.labels, train_ds.dt, dict(train_ds.metadata)),
            out=a.out,
        )
        mem = load_model(a.out)
        train_info = {
            "preset": a.preset,
            "epochs": a.epochs,
            "min_loss": r.min_loss[0],
            "wall_s": time.perf_counter() - t0,
            "out": a.out,
        }
        print(f"trained {a.preset} on {len(train_ds)} templates, {a.epochs} epochs: min loss {r.min_loss[0]:.2e}", flush=True)
    truth = np.array(mem.class_ids(labels))
    out = {"train": train_info, "test_trials": len(labels), "every": a.every, "iters": a.iters}
    templates = train_ds.trajectories.astype(np.float64)
    out["dtw_nn_prefix"] = dtw_eval(obs, np.array(labels), templates, list(train_ds.labels), mode="prefix")
    out["dtw_nn_open_end"] = dtw_eval(obs, np.array(labels), templates, list(train_ds.labels), mode="open_end")
    for k in ("dtw_nn_prefix", "dtw_nn_open_end"):
        print(f"{k:16s} Top-1 {fractions(out[k])}  Top-2 {fractions(out[k], 'top2')}", flush=True)
    for spec in a.configs.split(","):
        cfg = infer_config(spec, every=a.every, iters=a.iters)
        res = infer_batch(mem, obs, cfg)
        s = summarise(res.C_history, res.mse, truth, mem.classes)
        out[spec] = {"accuracy_vs_fraction": s["accuracy_vs_fraction"], "confidence": s["confidence"], "wall_s": res.wall_s}
        acc = s["accuracy_vs_fraction"]
        print(
            f"CERNet {spec:24s} Top-1 {fractions(acc)}  Top-2 {fractions(acc, 'top2')}"
            f"  AUROC {s['confidence']['auroc_top1_correct'] or float('nan'):.2f} ({res.wall_s:.0f} s)",
            flush=True,
        )
    write_json(a.json, out)


if __name__ == "__main__":
    main()
