"""Where more epochs stop helping a small recording: memory fidelity and Top-1 against the epochs.

    python bench/epoch_budget.py --out bench/out/epoch_budget [--letters abc,abcdefghij] [--repeats 1,3]
        [--scales 0.17,0.33,0.67,1] [--json out.json]

As a user would: `cernet record --backend sim --letters L --repeats R -o seed=1` (the training
takes: len(L) x R of them), a second recording of the same letters `-o seed=2 --repeats 10` (new
takes to recognise), then for each scale K a bare `cernet train --data TRAIN --epochs-scale K`
(the recipe's epochs times K; its memory fidelity from `--json`) and a bare `cernet infer --from
NEW` (Top-1 at 25 / 50 / 100 % observed, beside DTW-1NN). Prints one row per run and the wall time
of each training.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from cernet_cli.files import write_json

CERNET = [sys.executable, "-c", "from cernet_cli.cli import main; main()"]


def cli(*args, env=None) -> float:
    t = time.perf_counter()
    subprocess.run([*CERNET, *map(str, args)], check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("bench/out/epoch_budget"))
    ap.add_argument("--letters", default="abc,abcdefghij")
    ap.add_argument("--repeats", default="1,3")
    ap.add_argument("--scales", default="0.17,0.33,0.67,1")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    rows = []
    print(f"load {os.getloadavg()[0]:.2f}")
    print(f"{'takes':>6s}{'scale':>7s}{'epochs':>8s}{'train s':>9s}{'fidelity':>10s}  Top-1 25/50/100 %   DTW-1NN 25/50/100 %")
    for letters in a.letters.split(","):
        for reps in [int(r) for r in a.repeats.split(",")]:
            d = a.out / f"{letters}_{reps}"
            train, new = d / "train" / "demonstrations.npz", d / "new" / "demonstrations.npz"
            for path, takes, seed in ((train, reps, 1), (new, 10, 2)):  # the training takes, then the queries
                if not path.exists():
                    cli(
                        "record",
                        "--backend",
                        "sim",
                        "--letters",
                        letters,
                        "--repeats",
                        takes,
                        "-o",
                        f"seed={seed}",
                        "--out",
                        path.parent,
                        env=env,
                    )
            for k in [float(v) for v in a.scales.split(",")]:
                run = d / f"x{k:g}"
                tj, ij = run / "train.json", run / "infer.json"
                if not tj.exists():
                    args = ["train", "--data", train, "--epochs-scale", k, "--out", run, "--overwrite", "--json", tj]
                    wall = cli(*args, env=env)
                    doc = json.loads(tj.read_text())
                    doc["bench_wall_s"] = wall
                    tj.write_text(json.dumps(doc))
                if not ij.exists():
                    cli("infer", "--model", run, "--from", new, "--json", ij, env=env)
                t, i = json.loads(tj.read_text()), json.loads(ij.read_text())
                acc = {r["fraction"]: r["top1"] for r in i["accuracy_vs_fraction"]}
                peer = {r["fraction"]: r["top1"] for r in i.get("dtw_nn") or []}
                fid = (t.get("fidelity") or {}).get("ratio")
                row = {
                    "letters": letters,
                    "repeats": reps,
                    "takes": len(letters) * reps,
                    "scale": k,
                    "epochs": t.get("epochs"),
                    "train_wall_s": t["bench_wall_s"],
                    "fidelity": fid,
                    "top1": acc,
                    "dtw_nn": peer,
                }
                rows.append(row)
                f3 = "/".join(f"{acc.get(f, float('nan')):.2f}" for f in (0.25, 0.5, 1.0))
                p3 = "/".join(f"{peer.get(f, float('nan')):.2f}" for f in (0.25, 0.5, 1.0))
                fs = f"{fid:.2f}" if isinstance(fid, (int, float)) else "-"
                print(
                    f"{row['takes']:6d}{k:7g}{row['epochs'] or 0:8d}{row['train_wall_s']:9.0f}{fs:>10s}  {f3:18s} {p3}",
                    flush=True,
                )
    print(f"load after {os.getloadavg()[0]:.2f}")
    write_json(a.json, {"rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
