"""Memory fidelity against training time, recipes side by side (issue 23 item 3).

    OMP_NUM_THREADS=1 nice -n 10 python bench/fidelity.py --cases "pbd3:C:800|const1.5e-2;auto" \
        --every 200 --out runs/fid [--json bench/results/fidelity.json] [--figure docs/fidelity.png]

A case is data:preset:epochs|recipe;recipe... with data pbd1/pbd3/pbd5 (PbDlib 2Dletters, the first
k takes of every letter, as bench/recognition.py), builtin, or a dataset path.  A recipe is a name
of bench/time_to_quality.py's RECIPES (optionally @sN: seed N), or ``auto``: what
``training.recipe.auto_recipe`` chooses for the data (preset, epochs and all; the case's preset
and epochs are then ignored).  One seed trains; every ``--every`` epochs the best-so-far
checkpoint is copied aside; afterwards each copy's fidelity ratio is measured
(experiments.fidelity.model_fidelity: per-take class vectors fitted as the recogniser fits them).
Wall time is the training's alone.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from recognition import protocol_data  # noqa: E402
from time_to_quality import recipe as named_recipe  # noqa: E402

from cernet_cli.run_layout import SEED_PREFIX  # noqa: E402


def recipe(name: str) -> dict:
    """A RECIPES name of bench/time_to_quality.py, or train() keywords: lr=1.5e-2+alpha_decay_at=0.5+take_codes=1."""
    if "=" not in name:
        return named_recipe(name)
    kw: dict = {}
    for item in name.split("+"):
        k, v = item.split("=")
        kw[k] = (
            v
            if k in ("schedule", "activation", "augment")
            else (bool(int(v)) if k == "take_codes" else int(v) if k in ("warmup", "first_seed") else float(v))
        )
    return kw


def train_with_snapshots(ds, preset, epochs, every, kw, work: Path, threads):
    """Train once; (history, wall and CPU time at each epoch end, snapshot dirs every ``every`` epochs)."""
    from cernet_cli.training.config import from_options
    from cernet_cli.training.loop import train

    walls, cpus, snaps = [], [], {}
    t0, c0 = time.perf_counter(), time.process_time()

    def progress(done, loss, best):
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        if done % every == 1 and done > every:  # the checkpoint of epoch done-1 was just written
            d = work / f"ep{done - 1:05d}"
            d.mkdir(parents=True, exist_ok=True)
            for f in work.glob(SEED_PREFIX + "*"):
                shutil.copy2(f, d / f.name)
            snaps[done - 1] = d

    res = train(
        from_options(preset=preset, seeds=1, epochs=epochs, save_every=every, threads=threads, **kw),
        ds,
        out=work,
        progress=progress,
    )
    snaps[res.epochs_done] = work
    return res.history[:, 0], np.array(walls), np.array(cpus), snaps


def dataset(name: str):
    from cernet_cli.data.dataset import load_dataset

    if name.startswith("pbd"):
        return protocol_data(name, 0, 0)[0]
    return load_dataset(name)


def run(case: str, recipes: list[str], every: int, out: Path, threads: int) -> list[dict]:
    from cernet_cli.experiments.fidelity import model_fidelity
    from cernet_cli.model.memory import load_model
    from cernet_cli.training.recipe import auto_recipe

    data, preset, epochs = case.split(":")
    ds = dataset(data)
    rows = []
    for name in recipes:
        if name == "auto":
            kw = dict(auto_recipe(ds))
            preset, ep = kw.pop("preset"), int(kw.pop("epochs"))
        else:
            kw, ep = recipe(name), int(epochs)
        work = out / f"{data}_{preset}_{name}"
        shutil.rmtree(work, ignore_errors=True)
        hist, walls, cpus, snaps = train_with_snapshots(ds, preset, ep, every, kw, work, threads)
        points = []
        for e, d in sorted(snaps.items()):
            t0 = time.perf_counter()
            f = model_fidelity(load_model(d), ds)
            points.append(
                {
                    "epoch": e,
                    "wall_s": float(walls[e - 1]),
                    "cpu_s": float(cpus[e - 1]),
                    "min_loss": float(hist[:e].min()),
                    "ratio": f["ratio"],
                    "ratio_onehot": f.get("ratio_onehot"),
                    "regeneration_median": f["regeneration_median"],
                    "spread_median": f["spread_median"],
                    "fidelity_s": time.perf_counter() - t0,
                }
            )
            print(
                f"{data}:{preset} {name:>18} ep {e:5d} wall {walls[e - 1]:6.0f}s cpu {cpus[e - 1]:6.0f}s loss {hist[:e].min():.2e} "
                f"fidelity {f['ratio']:.3f} (one-hot {f.get('ratio_onehot') or float('nan'):.3f}; regen "
                f"{10 * f['regeneration_median']:.3f} / spread {10 * f['spread_median']:.3f} x1e-1; "
                f"measured in {time.perf_counter() - t0:.0f}s) load {os.getloadavg()[0]:.1f}",
                flush=True,
            )
        rows.append(
            {
                "data": data,
                "preset": preset,
                "recipe": name,
                "kwargs": kw,
                "epochs": ep,
                "epochs_per_s": len(hist) / walls[-1],
                "points": points,
            }
        )
    return rows


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    datas = list(dict.fromkeys(r["data"] for r in rows))
    fig, ax = plt.subplots(1, len(datas), figsize=(6.5 * len(datas), 4.5), squeeze=False)
    for i, data in enumerate(datas):
        a = ax[0, i]
        for r in (r for r in rows if r["data"] == data):
            p = r["points"]
            a.plot([q["epoch"] for q in p], [q["ratio"] for q in p], "o-", label=f"{r['preset']} {r['recipe']}")
            if any(q.get("ratio_onehot") for q in p):
                a.plot(
                    [q["epoch"] for q in p],
                    [q["ratio_onehot"] for q in p],
                    "x:",
                    color=a.lines[-1].get_color(),
                    label=f"{r['preset']} {r['recipe']}: one-hot regeneration",
                )
        a.axhline(0.5, color="k", ls="--", lw=1, label="goal 0.5")
        a.axhline(1.0, color="grey", ls=":", lw=1, label="as far as the nearest other take")
        a.set(
            xlabel="training epochs (the machine's load changes seconds, not epochs)",
            ylabel="fidelity ratio (median DTW regen / nearest other take)",
            title=f"{data}: lower is better",
        )
        a.set_ylim(bottom=0)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default="pbd3:C:800|const1.5e-2;auto")
    ap.add_argument("--every", type=int, default=200)
    ap.add_argument("--out", type=Path, default=Path("runs/fid"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--replot", action="store_true", help="only redraw the figure from --json")
    a = ap.parse_args()
    if a.replot:
        figure(json.loads(a.json.read_text())["rows"], a.figure or a.json.with_suffix(".png"))
        return
    a.out.mkdir(parents=True, exist_ok=True)
    js = a.json or a.out / "fidelity.json"
    old = json.loads(js.read_text())["rows"] if js.is_file() else []  # runs add up across calls
    rows = []
    for case in a.cases.split(","):
        case, _, rs = case.partition("|")
        rows += run(case, rs.split(";") if rs else ["const1.5e-2"], a.every, a.out, a.threads)
        keep = [
            r for r in old if (r["data"], r["preset"], r["recipe"]) not in {(q["data"], q["preset"], q["recipe"]) for q in rows}
        ]
        js.parent.mkdir(parents=True, exist_ok=True)
        js.write_text(json.dumps({"rows": keep + rows}, indent=1))
        figure(keep + rows, a.figure or a.out / "fidelity.png")
    print(f"-> {js}")


if __name__ == "__main__":
    main()
