"""`python bench/infer_compare.py --run SET/SETTING=J ...`: several `cernet infer --json J` runs side by side.

Each run is named ``SET/SETTING`` (say ``recording/default`` and ``recording/--end-window 0.12``):
one colour a set, one line style a setting. Printed: Top-1, AUROC and ECE of p(class) at each
fraction observed that the JSONs score (25 / 50 / 75 / 100 %); ``--figure F`` draws them as three
panels against the fraction observed (``--floor``: with each run's ``ece_floor``, the ECE that
perfectly calibrated confidences would score on its trials, as a thin line of its colour)::

    python bench/infer_compare.py --run "recording/default=runs/a/infer.json" \\
        --run "recording/end window 0.12=runs/b/infer.json" --figure docs/end_window.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

PANELS = (("accuracy", "Top-1"), ("auroc", "AUROC of p(top class)"), ("ece", "ECE"))


def load(runs: list[str]) -> list[dict]:
    out = []
    for r in runs:
        name, _, path = r.partition("=")
        data, _, setting = name.partition("/")
        if not path or not setting:
            raise SystemExit(f"--run wants SET/SETTING=JSON, got {r!r}")
        s = json.loads(Path(path).read_text())
        out.append({"set": data, "setting": setting, "json": path, "trials": s["trials"], "by_fraction": s["calibration"]})
    return out


def figure(rows: list[dict], path: str, floor: bool = False) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = list(dict.fromkeys(r["set"] for r in rows))
    settings = list(dict.fromkeys(r["setting"] for r in rows))
    styles = ["-", "--", ":", "-."]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.8))
    for r in rows:
        colour = f"C{sets.index(r['set'])}"
        style = styles[settings.index(r["setting"]) % len(styles)]
        f = [100 * b["fraction"] for b in r["by_fraction"]]
        for ax, (key, _) in zip(axes, PANELS):
            v = [b[key] for b in r["by_fraction"]]
            pts = [(x, y) for x, y in zip(f, v) if y is not None]  # no AUROC where no error is left
            ax.plot(*zip(*pts), style, color=colour, marker="o", ms=3)
        if floor:
            axes[2].plot(f, [b["ece_floor"] for b in r["by_fraction"]], style, color=colour, lw=0.7, alpha=0.6)
    for ax, (_, title) in zip(axes, PANELS):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("% of the take observed")
        ax.set_xticks([25, 50, 75, 100])
        ax.grid(alpha=0.3)
    axes[1].axhline(0.85, color="grey", lw=0.8, ls=":")
    axes[2].axhline(0.05, color="grey", lw=0.8, ls=":")
    from matplotlib.lines import Line2D

    trials = {s: " / ".join(dict.fromkeys(str(r["trials"]) for r in rows if r["set"] == s)) for s in sets}
    handles = [Line2D([], [], color=f"C{i}", marker="o", ms=3, label=f"{s} ({trials[s]} trials)") for i, s in enumerate(sets)]
    handles += [Line2D([], [], color="black", ls=styles[i % len(styles)], label=s) for i, s in enumerate(settings)]
    if floor:
        handles.append(Line2D([], [], color="black", lw=0.7, alpha=0.6, label="ECE of calibrated confidences"))
    rows_of_legend = 1 if len(handles) <= 5 else 2
    fig.legend(handles=handles, loc="lower center", ncol=-(-len(handles) // rows_of_legend), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06 + 0.05 * rows_of_legend, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", action="append", required=True, help="SET/SETTING=path of a `cernet infer --json` file")
    ap.add_argument("--figure", default=None, help="a PNG of Top-1, AUROC and ECE against the fraction observed")
    ap.add_argument("--floor", action="store_true", help="--figure: each run's ECE floor (calibrated confidences) beside its ECE")
    a = ap.parse_args(argv)
    rows = load(a.run)
    for r in rows:
        cells = [
            f"{b['fraction']:.0%} {b['accuracy']:.3f} / {'n/a' if b['auroc'] is None else format(b['auroc'], '.3f')} / {b['ece']:.3f}"
            for b in r["by_fraction"]
        ]
        print(f"{r['set']}, {r['setting']} ({r['trials']} trials; Top-1 / AUROC / ECE): " + "   ".join(cells))
    if a.figure:
        figure(rows, a.figure, a.floor)
    return rows


if __name__ == "__main__":
    main()
