"""Training speed by intra-op thread setting, alone and beside a competing process, in one run.

    python bench/threads.py [--epochs 30] [--cases E:1,F:10] [--json out.json]

For each case (preset:seeds on the paper data, or the built-in alphabet without ../shared), the
time per epoch with: the project's default (cernet_cli.compute's policy), 1 thread, 2 threads and
torch's own default (one per core); first with nothing else started by this script, then beside
one competing process (a 1-thread torch training job, as a second user would run).  Each row
gives the ratio to the best setting of that condition: the policy's goal is <= 1.3x everywhere.
The load average is printed beside each condition (a shared machine is never really idle).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA  # noqa: E402

from cernet_cli.compute import choose_threads, model_work  # noqa: E402
from cernet_cli.constants import get_preset  # noqa: E402
from cernet_cli.data.dataset import import_raw_npy, load_dataset  # noqa: E402
from cernet_cli.training.config import TrainConfig  # noqa: E402
from cernet_cli.training.loop import train  # noqa: E402

TORCH_DEFAULT = torch.get_num_threads()
COMPETITOR = (
    "import torch, time; torch.set_num_threads(1); from cernet_cli.training.loop import train; "
    "t = time.time()\nwhile time.time() - t < {s}: train('builtin', 'E', epochs=20, save_every=0, threads=1)"
)


def epoch_time(ds, preset: str, seeds: int, epochs: int, threads: int) -> float:
    torch.set_num_threads(threads)
    train(TrainConfig(preset=preset, seeds=seeds, epochs=2, save_every=None, threads=threads), ds)  # warm-up
    t = time.perf_counter()
    train(TrainConfig(preset=preset, seeds=seeds, epochs=epochs, save_every=None, threads=threads), ds)
    return (time.perf_counter() - t) / epochs


def run_condition(ds, cases, epochs) -> list[dict]:
    rows = []
    for preset, seeds in cases:
        work = model_work(get_preset(preset).nodes, seeds, len(ds))
        policy, why = choose_threads(work)
        settings = {"default (policy)": policy, "1 thread": 1, "2 threads": 2, f"torch default ({TORCH_DEFAULT})": TORCH_DEFAULT}
        times = {name: epoch_time(ds, preset, seeds, epochs, n) for name, n in settings.items()}
        best = min(times.values())
        for name, s in times.items():
            rows.append(
                {
                    "case": f"{preset} x{seeds}",
                    "setting": name,
                    "threads": settings[name],
                    "s_per_epoch": s,
                    "ratio_to_best": s / best,
                    "policy_reason": why if name.startswith("default") else None,
                }
            )
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--cases", default="E:1,F:10")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    cases = [(c.split(":")[0], int(c.split(":")[1])) for c in a.cases.split(",")]
    ds = import_raw_npy(PAPER_DATA) if PAPER_DATA.exists() else load_dataset("builtin")
    out = {"cores": os.cpu_count(), "torch_default_threads": TORCH_DEFAULT, "conditions": {}}
    for cond in ("alone", "beside one competing process"):
        comp = None
        if cond != "alone":
            env = {**os.environ, "OMP_NUM_THREADS": "1"}
            comp = subprocess.Popen([sys.executable, "-c", COMPETITOR.format(s=3600)], env=env)
            time.sleep(5)
        try:
            load = os.getloadavg()[0]
            rows = run_condition(ds, cases, a.epochs)
        finally:
            if comp is not None:
                comp.kill()
                comp.wait()
        out["conditions"][cond] = {"load_average_1min": load, "rows": rows}
        print(f"\n== {cond} (load average {load:.2f})")
        print(f"{'case':8s} {'setting':22s} {'threads':>7s} {'s/epoch':>9s} {'x best':>7s}")
        for r in rows:
            print(
                f"{r['case']:8s} {r['setting']:22s} {r['threads']:7d} {r['s_per_epoch']:9.4f} {r['ratio_to_best']:7.2f}"
                + (f"   ({r['policy_reason']})" if r["policy_reason"] else "")
            )
    worst = max(r["ratio_to_best"] for c in out["conditions"].values() for r in c["rows"] if r["setting"].startswith("default"))
    print(f"\nworst default/best ratio: {worst:.2f} (goal <= 1.3)")
    out["worst_default_ratio"] = worst
    if a.json:
        a.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
