"""Training throughput per preset on the paper data: epochs/s, 1 seed and 10 seeds batched.

    python bench/train_throughput.py [--epochs 20] [--presets ABCDEF] [--threads 2]

Prints epochs/s, achieved GFLOP/s and the fraction of a torch fp32 matmul peak measured in the
same run, and the projected wall time of the paper protocol (10 seeds x 10,000 epochs).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA, matmul_peak_gflops, train_flops_per_epoch  # noqa: E402

from cernet_cli.constants import get_preset  # noqa: E402
from cernet_cli.data.dataset import import_raw_npy
from cernet_cli.training.bptt_adam import train


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--presets", default="ABCDEF")
    ap.add_argument("--seeds", default="1,10")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--autograd", action="store_true", help="also time the autograd reference path")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    ds = import_raw_npy(PAPER_DATA)
    peak = matmul_peak_gflops()
    print(f"torch {torch.__version__}, {a.threads} threads, fp32 matmul peak {peak:.1f} GFLOP/s")
    rows = []
    paths = [False, True] if a.autograd else [False]
    print(
        f"{'preset':8s}{'path':>9s}{'seeds':>6s}{'epoch/s':>9s}{'s/epoch':>9s}{'GFLOP/s':>9s}{'%peak':>7s}{'10x10k (min)':>14s}"
    )
    for pid in a.presets:
        p = get_preset(pid)
        for s in [int(v) for v in a.seeds.split(",")]:
            for ag in paths:
                train(ds, pid, seeds=s, epochs=2, save_every=0, autograd=ag)  # warm-up
                t = time.perf_counter()
                train(ds, pid, seeds=s, epochs=a.epochs, save_every=0, autograd=ag)
                spe = (time.perf_counter() - t) / a.epochs
                gf = train_flops_per_epoch(p.nodes, len(ds), ds.steps, s) / spe / 1e9
                proj = spe * 10_000 * (10 / s) / 60
                r = {
                    "preset": pid,
                    "path": "autograd" if ag else "manual",
                    "seeds": s,
                    "epochs_per_s": 1 / spe,
                    "s_per_epoch": spe,
                    "gflops": gf,
                    "frac_peak": gf / peak,
                    "paper_protocol_min": proj,
                }
                rows.append(r)
                print(f"{pid:8s}{r['path']:>9s}{s:6d}{1 / spe:9.2f}{spe:9.3f}{gf:9.1f}{100 * gf / peak:7.1f}{proj:14.1f}")
    if a.json:
        a.json.write_text(json.dumps({"peak_gflops": peak, "threads": a.threads, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
