"""Training loss against epoch for checkpoints side by side, with the epochs a seed went back to its
best weights (training/recovery.py) marked.

    python bench/loss_curves.py --out docs/recovery_loss.png \
        "before (--no-recover)=runs/a/model/seed_00.json" "after=runs/b/model/seed_00.json" [--panels 2]

Each argument is LABEL=SEED_JSON (a checkpoint's metadata: its loss_history, best_epoch and, with
recover, went_back_at).  ``--panels N``: the curves in N side-by-side panels, in order (e.g. two
pairs of before / after); ``--titles``: one per panel, separated by ``|``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("curves", nargs="+", help="LABEL=SEED_JSON")
    ap.add_argument("--out", required=True)
    ap.add_argument("--panels", type=int, default=1)
    ap.add_argument("--titles", default="")
    a = ap.parse_args(argv)
    from cernet_cli.report.figures import _plt, save_figure

    plt = _plt()
    per = -(-len(a.curves) // a.panels)
    fig, axes = plt.subplots(1, a.panels, figsize=(6.5 * a.panels, 4), squeeze=False, sharey=True)
    titles = a.titles.split("|") if a.titles else []
    for i, spec in enumerate(a.curves):
        label, path = spec.split("=", 1)
        meta = json.loads(Path(path).read_text())
        h = np.array([np.nan if v is None else v for v in meta["loss_history"]], dtype=float)
        ax = axes[0, i // per]
        c = f"C{i % per}"
        ax.plot(np.arange(len(h)), h, color=c, lw=0.8, label=f"{label}: min {np.nanmin(h):.2g} at epoch {meta['best_epoch']:,}")
        ax.plot(meta["best_epoch"], np.nanmin(h), "o", color=c, ms=5)
        for k, e in enumerate(meta.get("went_back_at", [])):
            ax.axvline(e, color=c, ls=":", lw=1.2, label="went back to its best" if k == 0 else None)
    for j, ax in enumerate(axes[0]):
        ax.set_yscale("log")
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8, loc="upper right")
        if j < len(titles):
            ax.set_title(titles[j], fontsize=10)
    axes[0, 0].set_ylabel("training loss (per step; dot: the epoch kept)")
    fig.tight_layout()
    print(save_figure(fig, Path(a.out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
