"""Per-take hypotheses: the class vectors learnt in training (the checkpoint's take codes) against
vectors fitted after training on the frozen weights (``fit_demo_C``, 300 Adam steps from the
one-hot) and against one-hot only, on the same model and queries: memory fidelity, the fitted
temperature and Top-1 at 25/50/75/100 % observed (issue 23).

    python bench/take_codes.py --model runs/pbd3 --train pbd3/train.npz --query pbd3/query.npz --json out.json
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cernet_cli import load_model
from cernet_cli.data.dataset import load_dataset
from cernet_cli.files import write_json
from cernet_cli.inference import calibration as Cal
from cernet_cli.inference import hypotheses as Hyp
from cernet_cli.inference import recognisers as Rec
from cernet_cli.inference.config import InferConfig
from cernet_cli.metrics.fidelity import fidelity_ratio
from cernet_cli.metrics.recognition import accuracy_vs_fraction


def main(a) -> None:
    mem = load_model(a.model)
    tr, q = load_dataset(a.train), load_dataset(a.query)
    x, labels = np.asarray(tr.trajectories, dtype=np.float64), list(tr.labels)
    cls = np.array(mem.class_ids(labels))
    variants = {"learnt": mem.take_codes(labels)}
    if variants["learnt"] is None:
        print("this model holds no take codes for these takes (trained without --take-codes?)")
        del variants["learnt"]
    t0 = time.perf_counter()
    variants["fitted"] = Hyp.fit_demo_C(mem, mem.to_norm(x), cls, 300)
    print(f"fitted 300 Adam steps x {len(x)} takes in {time.perf_counter() - t0:.0f} s")
    variants["onehot"] = None
    qx, truth = np.asarray(q.trajectories, dtype=np.float64), np.array(mem.class_ids(list(q.labels)))
    out = {}
    for name, C in variants.items():
        Cg = np.eye(len(mem.classes))[cls] if C is None else C
        fid = fidelity_ratio(mem.from_norm(Hyp.generate(mem, Cg, x.shape[1])), x, labels)
        cal = Cal.calibrate(mem, x, labels, InferConfig(), demos=C is not None, demo_C=C)
        acc = accuracy_vs_fraction(Rec.recognise_batch(mem, qx, InferConfig(), cal).probabilities, truth)
        top1 = [r["top1"] for r in acc]
        out[name] = {"fidelity": fid["ratio"], "top1": top1, "fractions": [r["fraction"] for r in acc]}
        print(f"{name:8s} fidelity {fid['ratio']:.3f}  Top-1 " + " / ".join(f"{v:.3f}" for v in top1), flush=True)
    write_json(a.json, out)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--train", required=True, help="the model's training takes (.npz)")
    ap.add_argument("--query", required=True, help="new takes to recognise (.npz)")
    ap.add_argument("--json", default=None)
    main(ap.parse_args())
