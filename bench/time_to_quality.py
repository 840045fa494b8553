"""Time to quality: closed-loop sim DTW and min loss against epochs and wall time, recipes side by side.

    OMP_NUM_THREADS=1 nice -n 5 python bench/time_to_quality.py [--cases builtin:E:1200,paper:F:800]
        [--recipes const1e-2,cosine1e-2,...] [--every 200] [--out runs/ttq] [--threads 1]

A case may name its own recipes: --cases "builtin:C:2000|const1e-2,paper:F:1200|const1e-2-leaky;const3e-3".
A recipe name may end in @sN to train seed N instead of seed 0 (const1.5e-2@s2): seeds differ by
more than most recipes do, so compare recipes over a few seeds.

For each case (data:preset:epochs) and recipe, one seed trains (training.loop.train); every
``--every`` epochs the best-so-far checkpoint is copied aside. After training each snapshot
generates all letters in closed loop on the simulator (experiments/generate.generate, sim
backend) and is scored by the paper's DTW (Generation.score) and by DTW-1NN against the training
letters (how many of the 26 read correctly). Wall time is the training's alone (evaluation is
done afterwards, so it does not count). Writes <out>/time_to_quality.json and .png.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA  # noqa: E402

from cernet_cli.run_layout import SEED_PREFIX  # noqa: E402

# name -> train() keyword arguments
RECIPES = {
    "const3e-3": dict(lr=3e-3),
    "const1e-2": dict(lr=1e-2),
    "cosine1e-2": dict(lr=1e-2, schedule="cosine", warmup=50),
    "cosine2e-2": dict(lr=2e-2, schedule="cosine", warmup=50),
    "onecycle2e-2": dict(lr=2e-2, schedule="onecycle"),
    "const1e-2+adecay0.8": dict(lr=1e-2, alpha_decay_at=0.8),
    "cosine1e-2+adecay0.8": dict(lr=1e-2, schedule="cosine", warmup=50, alpha_decay_at=0.8),
    "const1e-2-leaky": dict(lr=1e-2, activation="leaky_relu"),
    "cosine1e-2-leaky": dict(lr=1e-2, schedule="cosine", warmup=50, activation="leaky_relu"),
    "cosine2e-2-leaky": dict(lr=2e-2, schedule="cosine", warmup=50, activation="leaky_relu"),
    "onecycle2e-2-leaky": dict(lr=2e-2, schedule="onecycle", activation="leaky_relu"),
    "const1.5e-2": dict(lr=1.5e-2),
    "const2e-2": dict(lr=2e-2),
    "const1e-2+adecay0.5": dict(lr=1e-2, alpha_decay_at=0.5),
    "cosine1e-2+adecay0.5": dict(lr=1e-2, schedule="cosine", warmup=50, alpha_decay_at=0.5),
    "cosine1e-2-leaky+adecay0.5": dict(lr=1e-2, schedule="cosine", warmup=50, alpha_decay_at=0.5, activation="leaky_relu"),
    "cosine2e-2-leaky+adecay0.5": dict(lr=2e-2, schedule="cosine", warmup=50, alpha_decay_at=0.5, activation="leaky_relu"),
    "cosine3e-2-leaky+adecay0.5": dict(lr=3e-2, schedule="cosine", warmup=50, alpha_decay_at=0.5, activation="leaky_relu"),
}


def recipe(name: str) -> dict:
    """train() keywords of a recipe name, with an optional @sN suffix (seed N)."""
    base, _, seed = name.partition("@s")
    if base not in RECIPES:
        raise SystemExit(f"unknown recipe {base!r}; known: {', '.join(RECIPES)}")
    return {**RECIPES[base], **({"first_seed": int(seed)} if seed else {})}


def data_path(name: str) -> str:
    return str(PAPER_DATA) if name == "paper" else name


def train_with_snapshots(ds, preset, epochs, every, recipe, work: Path, threads):
    """Train once; returns (history (epochs,), wall time at each epoch end (epochs,), snapshot dirs)."""
    from cernet_cli.training.config import from_options
    from cernet_cli.training.loop import train

    walls, snaps = [], {}
    t0 = time.perf_counter()

    def progress(done, loss, best):
        walls.append(time.perf_counter() - t0)
        if done % every == 1 and done > every:  # the checkpoint of epoch done-1 was just written
            d = work / f"ep{done - 1:05d}"
            d.mkdir(parents=True, exist_ok=True)
            for f in work.glob(SEED_PREFIX + "*"):
                shutil.copy2(f, d / f.name)
            snaps[done - 1] = d

    res = train(
        from_options(preset=preset, seeds=1, epochs=epochs, save_every=every, threads=threads, **recipe),
        ds,
        out=work,
        progress=progress,
    )
    snaps[res.epochs_done] = work  # the final checkpoint
    return res.history[:, 0], np.array(walls), snaps


def evaluate(ckpt: Path, ds, robot) -> dict:
    from cernet_cli.experiments.generate import generate
    from cernet_cli.metrics.dtw import nearest_letters
    from cernet_cli.model.memory import load_model

    mem = load_model(ckpt)
    g = generate(mem, robot, mem.classes)
    named, _ = nearest_letters(g.observed, ds.trajectories, ds.labels)
    return {
        "dtw": g.score(ds)["mean"],
        "read": int(sum(a == b for a, b in zip(named, g.labels))),
        "misread": {a: b for a, b in zip(g.labels, named) if a != b},
    }


def run_case(case: str, recipes: list[str], every: int, out: Path, threads) -> list[dict]:
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.robot.loop import session
    from cernet_cli.robot.registry import make_backend

    data, preset, epochs = case.split(":")
    ds = load_dataset(data_path(data))
    rows = []
    for name in recipes:
        work = out / f"{data}_{preset}_{name}"
        shutil.rmtree(work, ignore_errors=True)
        hist, walls, snaps = train_with_snapshots(ds, preset, int(epochs), every, recipe(name), work, threads)
        points = []
        with session(make_backend("sim", {"seed": 0})) as robot:
            for ep, d in sorted(snaps.items()):
                ev = evaluate(d, ds, robot)
                points.append({"epoch": ep, "wall_s": float(walls[ep - 1]), "min_loss": float(hist[:ep].min()), **ev})
                print(
                    f"{case} {name:>22} ep {ep:5d} wall {walls[ep - 1]:6.0f}s min loss {hist[:ep].min():.3e} "
                    f"DTW {10 * ev['dtw']:.3f}e-1 read {ev['read']}/{len(ds.classes)} {ev['misread']}",
                    flush=True,
                )
        rows.append(
            {"case": case, "recipe": name, "kwargs": recipe(name), "epochs_per_s": len(hist) / walls[-1], "points": points}
        )
    return rows


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(r["case"] for r in rows))
    fig, ax = plt.subplots(len(cases), 3, figsize=(15, 4 * len(cases)), squeeze=False)
    for i, case in enumerate(cases):
        for r in (r for r in rows if r["case"] == case):
            p = r["points"]
            ep, wall = [q["epoch"] for q in p], [q["wall_s"] for q in p]
            ax[i, 0].plot(ep, [10 * q["dtw"] for q in p], "o-", label=r["recipe"])
            ax[i, 1].plot(wall, [10 * q["dtw"] for q in p], "o-", label=r["recipe"])
            ax[i, 2].semilogy(ep, [q["min_loss"] for q in p], "o-", label=r["recipe"])
        ax[i, 0].set(xlabel="epoch", ylabel="closed-loop sim DTW (x1e-1)", title=case)
        ax[i, 1].set(xlabel="training wall time (s, this machine, 1 thread)", ylabel="DTW (x1e-1)", title=case)
        ax[i, 2].set(xlabel="epoch", ylabel="min loss (Eq. 7, mean)", title=case)
        for a in ax[i]:
            a.grid(alpha=0.3)
        ax[i, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--cases",
        default="builtin:E:1200,paper:F:800",
        help="data:preset:epochs, comma-separated (data: builtin, paper, or a dataset path)",
    )
    ap.add_argument(
        "--recipes",
        default="const1e-2,cosine1e-2,onecycle2e-2,const1e-2+adecay0.8",
        help=f"comma-separated, from {', '.join(RECIPES)}",
    )
    ap.add_argument("--every", type=int, default=200, help="evaluate every this many epochs")
    ap.add_argument("--out", type=Path, default=Path("runs/ttq"))
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    import os

    a.out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    meta = {"load_before": os.getloadavg(), "threads": a.threads, "every": a.every}
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    train(TrainConfig(preset="A", epochs=2, threads=a.threads), "builtin")  # warm-up (imports, first-call costs) before timing
    for case in a.cases.split(","):
        recipes = a.recipes.split(",")
        if "|" in case:  # per-case recipes: "paper:F:800|const3e-3,cosine1e-2"
            case, rs = case.split("|")
            recipes = rs.split(";") if ";" in rs else [rs]
        rows += run_case(case, recipes, a.every, a.out, a.threads)
        meta["load_after"] = os.getloadavg()
        (a.out / "time_to_quality.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
        figure(rows, a.out / "time_to_quality.png")
    print(f"-> {a.out / 'time_to_quality.json'}, {a.out / 'time_to_quality.png'}")


if __name__ == "__main__":
    main()
