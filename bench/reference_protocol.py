"""The paper's protocol, reduced, for both training rules, and the reference rule's ablations.

Trains (one torch thread, sequentially) OUT/<tag>/<preset> run folders:
  reference        --rule release, presets A-F, SEEDS x EPOCHS
  bptt             --rule bptt (lr 3e-3, tanh), presets A-F, SEEDS x EPOCHS
  ref_base         reference, C and F, SEEDS x ABLATION_EPOCHS             (the ablations' baseline)
  ref_upper        ... F with --learn-upper-recurrent                       (C has no upper layer)
  ref_nodecay      ... C and F with --no-alpha-x-decay
  ref_initdefault  ... C and F with --init default
  ref_tanh, ref_keepbest, ref_mean, ref_noclamp   ... --activation tanh, --keep best,
                   --mean-deltas, --no-clamp (the remaining switches)
Seeds are 1..SEEDS (the release's numbering).  A run whose run.json says it finished with the
same seeds and epochs is skipped, so re-running resumes (losing at most the run in progress).
Then ``cernet evaluate`` (closed loop on the sim backend, no DMP, no perturbation) per tag, and
``--tables`` prints Markdown tables (Table II in both loss normalisations, Table III, the
single-vs-multi Mann-Whitney tests and the ablations) from OUT.

    OMP_NUM_THREADS=1 nohup nice -n 10 python bench/reference_protocol.py --out bench/out/refproto &
    python bench/reference_protocol.py --out bench/out/refproto --tables

Or train the two rules with ``cernet sweep`` (resumable, on Ray or in-process) and evaluate and
tabulate its run folders (<preset>_<rule>) here:

    cernet sweep --preset A,B,C,D,E,F --rule bptt,release --seeds 10 --first-seed 1 --epochs 10000 \
        --data ../shared/data/reachy_alphabet_26x100x3.npy --out runs/paper
    python bench/reference_protocol.py --sweep runs/paper --out bench/out/paper
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA  # noqa: E402

from cernet_cli.run_layout import CONFIG_GLOB, RUN_JSON  # noqa: E402

PRESETS = "ABCDEF"
ABLATIONS = {
    "ref_base": {},
    "ref_upper": {"learn_upper_recurrent": True},
    "ref_nodecay": {"alpha_x_decay": False},
    "ref_initdefault": {"init": "default"},
    "ref_tanh": {"activation": "tanh"},
    "ref_keepbest": {"keep": "best"},
    "ref_mean": {"mean_deltas": True},
    "ref_noclamp": {"clamp": None},
}
EVALS = {
    "reference": [("reference", p) for p in PRESETS],
    "bptt": [("bptt", p) for p in PRESETS],
    "ref_base": [("ref_base", "C"), ("ref_base", "F")],
    "ref_upper": [("ref_base", "C"), ("ref_upper", "F")],
    "ref_nodecay": [("ref_nodecay", "C"), ("ref_nodecay", "F")],
    **{t: [(t, "C"), (t, "F")] for t in ABLATIONS if t not in ("ref_base", "ref_upper")},
}


def jobs(epochs: int, abl_epochs: int):
    out = [("reference", p, epochs, {}) for p in PRESETS]
    for tag, kw in ABLATIONS.items():
        out += [(tag, p, abl_epochs, kw) for p in "CF" if not (tag == "ref_upper" and p == "C")]
    return out + [("bptt", p, epochs, None) for p in PRESETS]


def finished(run: Path, seeds: int, epochs: int) -> bool:
    try:
        s = json.loads((run / RUN_JSON).read_text())
    except (OSError, ValueError):
        return False
    return len(s.get("seeds", [])) == seeds and s.get("epochs") == epochs and not s.get("interrupted")


def train_all(out: Path, seeds: int, epochs: int, abl_epochs: int) -> None:
    from cernet_cli.training.config import from_options
    from cernet_cli.training.loop import train

    for tag, p, ep, kw in jobs(epochs, abl_epochs):
        run = out / tag / p
        if finished(run, seeds, ep):
            print(f"skip {tag}/{p}", flush=True)
            continue
        t0 = time.perf_counter()
        rule = "bptt" if kw is None else "release"
        kw = dict(kw or {})
        act = kw.pop("activation", None)
        config = from_options(
            rule, preset=p, seeds=seeds, epochs=ep, first_seed=1, save_every=500, threads=1, activation=act, **kw
        )
        r = train(config, PAPER_DATA, out=run)
        print(f"{tag}/{p}: {ep} epochs x {seeds} seeds in {time.perf_counter() - t0:.0f} s, min loss {r.min_loss}", flush=True)


def link_sweep(sweep: Path, out: Path) -> None:
    """OUT/<rule>/<preset> -> SWEEP/<preset>_<rule> (symlinks), the layout the evaluation reads."""
    for rule in ("reference", "bptt"):
        for p in PRESETS:
            names = (f"{p}_release", f"{p}_reference") if rule == "reference" else (f"{p}_{rule}",)  # older sweeps: _reference
            src = next((sweep / n for n in names if (sweep / n).exists()), sweep / names[0]).resolve()
            dst = out / rule / p
            if (src / RUN_JSON).exists() and not dst.exists():
                dst.parent.mkdir(parents=True, exist_ok=True)
                dst.symlink_to(src, target_is_directory=True)


def evaluate_all(out: Path) -> None:
    for tag, runs in EVALS.items():
        js = out / f"eval_{tag}.json"
        if js.exists() or not all((out / t / p / RUN_JSON).exists() for t, p in runs):
            continue
        cmd = [
            sys.executable,
            "-c",
            "from cernet_cli.cli import main; main()",
            "evaluate",
            *[str(out / t / p) for t, p in runs],
            "--data",
            str(PAPER_DATA),
            "--backend",
            "sim",
            "--no-dmp",
            "--perturb",
            "none",
            "--out",
            str(out / f"report_{tag}"),
            "--json",
            str(js),
        ]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        print(f"evaluated {tag} in {time.perf_counter() - t0:.0f} s", flush=True)


# --- tables ----------------------------------------------------------------------------------------
def _pm(v, scale, nd=2):
    v = np.asarray(v, float) * scale
    return f"{v.mean():.{nd}f} ± {v.std(ddof=1) if v.size > 1 else 0:.{nd}f}"


def _losses(run: Path, key: str) -> list[float]:
    return [json.loads(p.read_text())[key] for p in sorted(run.glob(CONFIG_GLOB))]


def _fmt_p(p: float) -> str:
    return f"{p:.1e}" if p < 1e-3 else f"{p:.3f}"


def tables(out: Path) -> str:
    from cernet_cli import constants as K

    ev = {t: json.loads((out / f"eval_{t}.json").read_text()) for t in EVALS if (out / f"eval_{t}.json").exists()}
    lines = [
        "Table II — minimum training loss ×10⁻³ (mean ± sd over seeds)",
        "",
        "| preset | paper | reference, released loss | reference, ours | BPTT, ours |",
        "|---|---:|---:|---:|---:|",
    ]
    for p in PRESETS:
        pm = K.PAPER_MIN_LOSS_E3[p]
        ref, bp = out / "reference" / p, out / "bptt" / p
        cells = [
            _pm(_losses(ref, "min_loss_released"), 1e3),
            _pm(_losses(ref, "min_loss"), 1e3),
            _pm(_losses(bp, "min_loss"), 1e3) if bp.exists() else "–",
        ]
        lines.append(f"| {p} {K.PRESETS[p].name} | {pm[0]:.2f} ± {pm[1]:.2f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Table III (simulation) — DTW ×10⁻¹, closed loop (open loop in brackets)",
        "",
        "| preset | paper sim | reference | BPTT |",
        "|---|---:|---:|---:|",
    ]
    for p in PRESETS:
        pm = K.PAPER_DTW_SIM_E1[p]
        cells = []
        for t in ("reference", "bptt"):
            r = ev.get(t, {}).get("table3_sim", {}).get(p)
            cells.append(f"{r['mean'] * 10:.3f} ± {r['sd'] * 10:.3f} ({r['open_loop_mean'] * 10:.3f})" if r else "–")
        lines.append(f"| {p} {K.PRESETS[p].name} | {pm[0]:.2f} ± {pm[1]:.2f} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Single vs multi — per-letter DTW (one value per letter and seed), Mann–Whitney U",
        "",
        "| rule | pair | mean single / multi ×10⁻¹ | multi better | U | p two-sided | p one-sided (multi lower) |",
        "|---|---|---:|---|---:|---:|---:|",
    ]
    for t in EVALS:
        for s in ev.get(t, {}).get("single_vs_multi", []):
            lines.append(
                f"| {t} | {s['single']}–{s['multi']} | {s['mean_single'] * 10:.3f} / {s['mean_multi'] * 10:.3f} | "
                f"{'yes' if s['multi_better'] else 'no'} | {s['mannwhitney_u']:.0f} | {_fmt_p(s['mannwhitney_p'])} | "
                f"{_fmt_p(s['mannwhitney_p_multi_lower'])} |"
            )
    lines += [
        "",
        "Ablations (reference rule, C and F) — released loss ×10⁻³ / closed-loop DTW ×10⁻¹",
        "",
        "| setting | C loss | F loss | C DTW | F DTW |",
        "|---|---:|---:|---:|---:|",
    ]
    for t in [t for t in EVALS if t.startswith("ref_")]:
        runs = dict((p, out / tg / p) for tg, p in EVALS[t])
        r3 = ev.get(t, {}).get("table3_sim", {})
        cells = [_pm(_losses(runs[p], "min_loss_released"), 1e3) if runs[p].exists() else "–" for p in "CF"]
        cells += [f"{r3[p]['mean'] * 10:.3f} ± {r3[p]['sd'] * 10:.3f}" if p in r3 else "–" for p in "CF"]
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("bench/out/refproto"))
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--ablation-epochs", type=int, default=1000)
    ap.add_argument("--tables", action="store_true", help="only print the tables from OUT")
    ap.add_argument("--sweep", type=Path, help="evaluate the finished runs of a `cernet sweep` folder instead of training")
    a = ap.parse_args(argv)
    if a.sweep:
        link_sweep(a.sweep, a.out)
        evaluate_all(a.out)
    elif not a.tables:
        import torch

        torch.set_num_threads(1)
        train_all(a.out, a.seeds, a.epochs, a.ablation_epochs)
        evaluate_all(a.out)
    print(tables(a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
