"""What a mini-batch epoch costs now that its loss comes from its own batches.

    python bench/minibatch_epoch.py [--shots 5] [--epochs 6] [--repeats 3] [--json out.json]

Before the mini-batch change of bench/results/training_recipe.md "The epoch's loss from its own batches", an epoch of mini-batches began with a loss-only pass over the whole set
(best-so-far's loss); now the epoch's loss is the mean of its batches' losses and best-so-far keeps
the weights the epoch started from.  This times, on PbDlib K-shot (from ../shared) with the
several-take recipe's model and batch, an epoch as it is now and the same epoch plus the
whole-set pass it no longer takes, interleaved (``--repeats`` rounds of ``--epochs`` each, one
torch thread: the machines are shared and noisy, so the ratio is the figure), and prints the
time per epoch of both and their ratio.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import SHARED  # noqa: E402

from cernet_cli.data.dataset import Dataset  # noqa: E402
from cernet_cli.data.pbdlib import import_pbdlib  # noqa: E402
from cernet_cli.model.bptt import Want, loss_and_grads  # noqa: E402
from cernet_cli.training.config import from_options, resolve  # noqa: E402
from cernet_cli.training.parts import RunData  # noqa: E402
from cernet_cli.training.rules.bptt import BPTTRule  # noqa: E402


def k_shot(ds: Dataset, k: int) -> Dataset:
    seen: dict[str, int] = {}
    idx = []
    for i, l in enumerate(ds.labels):
        seen[l] = seen.get(l, 0) + 1
        if seen[l] <= k:
            idx.append(i)
    return Dataset(ds.trajectories[idx], [ds.labels[i] for i in idx], ds.dt, dict(ds.metadata))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shots", type=int, default=5)
    ap.add_argument("--epochs", type=int, default=6, help="epochs per timed round")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    torch.set_num_threads(1)
    ds = k_shot(import_pbdlib(SHARED / "data" / "pbdlib_2Dletters"), a.shots)
    config = resolve(from_options("bptt", data=ds, threads=1, device="cpu", save_every=None), ds)
    if config.rule.batch is None:
        raise SystemExit(f"{a.shots}-shot trains full batch with the defaults: no mini-batch epoch to time")
    rule = BPTTRule(config, RunData.load(config, ds), None)
    every = torch.arange(rule.x.shape[1])

    def whole_set_pass() -> None:  # what each epoch used to begin with
        loss_and_grads(rule.net, rule.class_vectors(every), rule.x, Want(want_params=False), weight=rule.weight(len(every)))

    now, before, e = [], [], 0
    rule.epoch(e)  # warm-up
    e += 1
    for _ in range(a.repeats):
        for timed, extra in ((now, None), (before, whole_set_pass)):
            t0 = time.perf_counter()
            for _ in range(a.epochs):
                if extra is not None:
                    extra()
                rule.epoch(e)
                e += 1
            timed.append((time.perf_counter() - t0) / a.epochs)
    n, b = float(np.median(now)), float(np.median(before))
    out = {
        "set": f"PbDlib {a.shots}-shot ({len(ds)} takes, batch {config.rule.batch})",
        "s_per_epoch_now": n,
        "s_per_epoch_with_whole_set_pass": b,
        "speedup": b / n,
        "epochs_in_the_same_time": b / n,
    }
    print(
        f"{out['set']}: an epoch now {n * 1e3:.0f} ms, with the whole-set pass {b * 1e3:.0f} ms "
        f"(median of {a.repeats} rounds of {a.epochs}, one thread): {b / n:.2f}x the epochs in the same time"
    )
    if a.json:
        a.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
