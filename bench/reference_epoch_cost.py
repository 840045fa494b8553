"""Cost of one release-rule epoch against one BPTT epoch, measured in the same run (goal: <= 0.5x).

Both train the same preset on the paper's Reachy letters for a few epochs through the public
API (``cernet_cli.training.loop.train``, rule "bptt" vs "release"), interleaved and
repeated; the figure is the fastest repeat of each (seconds per epoch) and their ratio.

    OMP_NUM_THREADS=1 python bench/reference_epoch_cost.py --preset F --seeds 1 --epochs 20 --repeats 3
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA  # noqa: E402

from cernet_cli.files import write_json  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="F")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    from cernet_cli.data.dataset import import_raw_npy
    from cernet_cli.training.config import from_options
    from cernet_cli.training.loop import train

    ds = import_raw_npy(PAPER_DATA)
    best = {"bptt": float("inf"), "release": float("inf")}
    for _ in range(a.repeats):
        for rule in best:
            t = time.perf_counter()
            config = from_options(rule, preset=a.preset, seeds=a.seeds, epochs=a.epochs, save_every=None, threads=a.threads)
            train(config, ds)
            best[rule] = min(best[rule], (time.perf_counter() - t) / a.epochs)
    ratio = best["release"] / best["bptt"]
    load = os.getloadavg()
    print(
        f"preset {a.preset}, {a.seeds} seed(s), {a.epochs} epochs x {a.repeats} repeats, {a.threads} thread(s), "
        f"load {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )
    print(f"BPTT epoch      {best['bptt'] * 1e3:8.1f} ms")
    print(f"release epoch   {best['release'] * 1e3:8.1f} ms")
    print(f"ratio release / BPTT = {ratio:.2f}  (goal <= 0.5)")
    write_json(
        a.json,
        {
            "preset": a.preset,
            "seeds": a.seeds,
            "epochs": a.epochs,
            "repeats": a.repeats,
            "threads": a.threads,
            "s_per_epoch": best,
            "ratio": ratio,
            "loadavg": load,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
