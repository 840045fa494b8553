"""Training throughput per preset on the paper data: torch's ops (the path before the compiled
kernel) against the numba kernel, side by side in one process, on the same batch.

    python bench/train_throughput.py [--epochs 10] [--rounds 3] [--presets ABCDEF] [--seeds 10]

For each preset the paths take turns, ``--rounds`` times, and each keeps its fastest round (the
machine is shared: a turn that another process slowed is not the path's speed):
  torch 1t   --kernel torch --threads 1: every gradient by torch ops (model/bptt.py), one thread
  numba 1t   --kernel numba --threads 1 (model/bptt_numba.py)
  numba      the defaults (--kernel auto, --threads by cernet_cli.compute's policy: two threads
             only for a large batch on an otherwise idle machine); the threads it chose are printed
Prints s/epoch, the ratio to torch 1t, achieved GFLOP/s and the fraction of a torch fp32 matmul
peak measured in the same run, and the projected wall time of the paper protocol (10 seeds x
10,000 epochs of the preset). The epoch time is read between the first and the last epoch's
progress callbacks (the run's set-up is not in it).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA, matmul_peak_gflops, train_flops_per_epoch  # noqa: E402

from cernet_cli.constants import get_preset  # noqa: E402
from cernet_cli.data.dataset import import_raw_npy  # noqa: E402
from cernet_cli.files import write_json  # noqa: E402
from cernet_cli.training.config import from_options  # noqa: E402
from cernet_cli.training.loop import train  # noqa: E402

PATHS = {"torch 1t": {"kernel": "torch", "threads": 1}, "numba 1t": {"kernel": "numba", "threads": 1}, "numba": {}}


def epoch_time(ds, pid: str, seeds: int, epochs: int, **kw) -> tuple[float, int]:
    """(seconds per epoch, threads used) of one run, between its first and last epoch."""
    stamps: list[float] = []
    train(
        from_options(preset=pid, seeds=seeds, epochs=epochs, save_every=None, lr=3e-3, **kw),
        ds,
        progress=lambda *a: stamps.append(time.perf_counter()),
    )
    from cernet_cli.model.kernels import member_threads

    return (stamps[-1] - stamps[0]) / (len(stamps) - 1), member_threads() if kw.get(
        "kernel"
    ) != "torch" else torch.get_num_threads()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--presets", default="ABCDEF")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    ds = import_raw_npy(PAPER_DATA)
    torch.set_num_threads(1)
    peak = matmul_peak_gflops()
    print(f"torch {torch.__version__}, fp32 matmul peak {peak:.1f} GFLOP/s (1 thread); load {os.getloadavg()[0]:.2f}")
    for kw in PATHS.values():  # compile (or load numba's cache) and warm up, outside the timings
        for pid in a.presets:
            train(from_options(preset=pid, seeds=2, epochs=2, save_every=None, lr=3e-3, **kw), ds)
    print(
        f"{'preset':8s}{'path':>10s}{'threads':>8s}{'s/epoch':>9s}{'ratio':>7s}{'GFLOP/s':>9s}{'%peak':>7s}{'10x10k (min)':>14s}"
    )
    rows, total = [], {k: 0.0 for k in PATHS}
    for pid in a.presets:
        best = {k: (float("inf"), 1) for k in PATHS}
        for _ in range(a.rounds):
            for name, kw in PATHS.items():
                t, n = epoch_time(ds, pid, a.seeds, a.epochs, **kw)
                best[name] = min(best[name], (t, n))
        flops = train_flops_per_epoch(get_preset(pid).nodes, len(ds), ds.steps, a.seeds)
        for name, (spe, n) in best.items():
            proj = spe * 10_000 * (10 / a.seeds) / 60
            total[name] += proj
            r = {
                "preset": pid,
                "path": name,
                "threads": n,
                "seeds": a.seeds,
                "s_per_epoch": spe,
                "ratio_to_torch": spe / best["torch 1t"][0],
                "gflops": flops / spe / 1e9,
                "frac_peak_1thread": flops / spe / 1e9 / peak,
                "paper_protocol_min": proj,
            }
            rows.append(r)
            print(
                f"{pid:8s}{name:>10s}{n:8d}{spe:9.3f}{r['ratio_to_torch']:7.2f}{r['gflops']:9.1f}"
                f"{100 * r['frac_peak_1thread']:7.1f}{proj:14.1f}"
            )
    print(
        "the six presets x 10 seeds x 10,000 epochs, one rule, one process: "
        + ", ".join(f"{k} {v:.0f} min" for k, v in total.items())
    )
    print(f"load after: {os.getloadavg()[0]:.2f}")
    if a.json:
        write_json(a.json, {"peak_gflops": peak, "rows": rows, "protocol_min": total, "load": os.getloadavg()[0]})


if __name__ == "__main__":
    main()
