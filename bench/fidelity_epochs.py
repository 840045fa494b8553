"""How faithful the memory of each take gets with the epochs: `cernet train --epochs-scale K` runs drawn.

    for k in 1 2 4; do cernet train --data pbd3/train.npz --epochs-scale $k --out runs/x$k; done
    python bench/fidelity_epochs.py --data pbd3/train.npz --models runs/x1 runs/x2 runs/x4 \\
        --letters a,s,z --out docs/fidelity_epochs.png [--json out.json]

Left: three takes of each chosen letter (grey) and each model's regeneration of them, open loop
from the zero state with the take's learnt class vector (what the fidelity ratio and recognition
by synthesis use), one colour per model.  Right: the memory fidelity ratio of each model against
its training time (run.json's wall_s), with the class-mean yardstick and the issue's goal (0.5).
Prints one line per model (epochs, seconds, fidelity).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cernet_cli.data.dataset import load_dataset  # noqa: E402
from cernet_cli.experiments.fidelity import model_fidelity  # noqa: E402
from cernet_cli.inference.hypotheses import generate
from cernet_cli.model.memory import load_model  # noqa: E402
from cernet_cli.report.figures import to_page_xy  # noqa: E402
from cernet_cli.run_layout import RUN_JSON


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--models", required=True, nargs="+", type=Path)
    ap.add_argument("--letters", default="a,s,z")
    ap.add_argument("--title", help="the data's name in the title (default: the file's)")
    ap.add_argument("--out", type=Path, default=Path("docs/fidelity_epochs.png"))
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    ds = load_dataset(a.data)
    letters = a.letters.split(",")
    rows = []
    fig = plt.figure(figsize=(13, 1.0 + 1.7 * len(a.models)))
    grid = fig.add_gridspec(len(a.models), len(letters) + 2, width_ratios=[1] * len(letters) + [0.15, 1.6])
    colours = plt.cm.viridis(np.linspace(0.05, 0.85, len(a.models)))
    for m, (path, colour) in enumerate(zip(a.models, colours)):
        mem = load_model(path)
        run = json.loads((path / RUN_JSON).read_text())
        fid = model_fidelity(mem, ds)
        rows.append(
            {
                "model": str(path),
                "epochs": run["epochs"],
                "units": "+".join(str(n) for n in run["nodes"]),
                "wall_s": run["wall_s"],
                **{k: fid[k] for k in ("ratio", "ratio_class_mean")},
            }
        )
        print(
            f"{path}: {run['epochs']:,} epochs, {run['wall_s']:.0f} s, fidelity {fid['ratio']:.2f} (class mean {fid['ratio_class_mean']:.2f})"
        )
        codes = mem.take_codes(list(ds.labels))  # every take's learnt vector (the checkpoint keeps them all)
        for j, letter in enumerate(letters):
            idx = [i for i, l in enumerate(ds.labels) if l == letter]
            x = np.asarray(ds.trajectories[idx], dtype=np.float64)
            if codes is not None:
                C = codes[idx]
            else:  # a model without per-take vectors: its class's one-hot
                C = np.eye(len(mem.classes))[mem.class_ids([letter] * len(idx))]
            g = mem.from_norm(generate(mem, C, x.shape[1]))
            ax = fig.add_subplot(grid[m, j])
            for k in range(len(idx)):  # as written on the page (the torso frame's -y right, x up)
                ax.plot(*to_page_xy(x[k]), color="0.6", lw=2.4)
                ax.plot(*to_page_xy(g[k]), color=colour, lw=1.0)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if m == 0:
                ax.set_title(f"'{letter}': {len(idx)} takes (grey)", fontsize=9)
            if j == 0:
                ax.set_ylabel(f"{rows[-1]['units']} units\n{run['epochs']:,} epochs", fontsize=9, color=colour)
    ax = fig.add_subplot(grid[:, -1])
    t = [r["wall_s"] / 60 for r in rows]
    f = [r["ratio"] for r in rows]
    for units in dict.fromkeys(r["units"] for r in rows):  # a line per network size, in time order
        mine = sorted((tt, ff) for r, tt, ff in zip(rows, t, f) if r["units"] == units)
        ax.plot(*zip(*mine), "-", color="0.7", zorder=1)
    ax.scatter(t, f, c=colours, s=50, zorder=2)
    for r, tt, ff in zip(rows, t, f):
        ax.annotate(
            f"{r['units']} u, {r['epochs']:,} ep: {ff:.2f}", (tt, ff), textcoords="offset points", xytext=(6, 6), fontsize=8
        )
    ax.axhline(rows[0]["ratio_class_mean"], color="tab:red", ls="--", lw=1)
    ax.text(max(t), rows[0]["ratio_class_mean"], "each class's mean take", color="tab:red", fontsize=8, ha="right", va="bottom")
    ax.axhline(0.5, color="tab:green", ls=":", lw=1)
    ax.text(min(t), 0.49, "goal 0.5", color="tab:green", fontsize=8, ha="left", va="top")
    ax.set_xlabel("training time (min, one core, load ~2)")
    ax.set_ylabel("memory fidelity (lower is better)")
    ax.set_ylim(0, max(f + [rows[0]["ratio_class_mean"]]) * 1.15)
    ax.set_title("fidelity against training time", fontsize=9)
    fig.suptitle(
        f"{a.title or a.data.name}: the network's regeneration of its training takes (coloured) over the takes (grey)",
        fontsize=10,
    )
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
