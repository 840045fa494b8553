"""The paper's protocol end to end: train 6 presets x N seeds x E epochs, then evaluate.

Paper protocol (hours on a 2-core machine):
    python bench/table2_table3.py --seeds 10 --epochs 10000 --out bench/out/paper
Scaled down (what the issue note reports):
    python bench/table2_table3.py --seeds 2 --epochs 1500 --out /tmp/bench_t23
The learning-rate / activation sweep of the hierarchy check (one OUT per setting):
    python bench/table2_table3.py --seeds 2 --epochs 2000 --lr 1e-2 --no-dmp --out /tmp/t23_lr1e-2
    python bench/table2_table3.py --seeds 2 --epochs 2000 --presets CF --activation leaky_relu --out /tmp/t23_leaky

Training writes run folders OUT/runs/<preset> (``cernet train`` format); ``--reuse`` skips a preset
whose folder already holds a finished run with the same seeds and epochs, so an interrupted
protocol resumes.  Then ``cernet_cli.experiments.tables.evaluate`` measures Table II, Table III's
simulation column (closed loop through the ``sim`` backend), single-vs-multi tests and the DMP
peer, and writes OUT/report/report.md + evaluation.json.  The tables are printed at the end.

One torch thread per process is the default: on a loaded 2-core machine, torch's default
intra-op threads spin against each other and an epoch of F became ~30x slower (7 s vs 0.25 s).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from cernet_cli.run_layout import RUN_JSON

PAPER_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "reachy_alphabet_26x100x3.npy"


def finished(run: Path, seeds: int, epochs: int, lr: float, activation: str) -> bool:
    """A finished run with the same seeds, epochs, learning rate and activation (run.json)."""
    try:
        s = json.loads((run / RUN_JSON).read_text())
    except (OSError, ValueError):
        return False
    return (
        len(s.get("seeds", [])) == seeds
        and s.get("epochs") == epochs
        and not s.get("interrupted")
        and s.get("lr") == lr
        and s.get("activation", "tanh") == activation
    )


def print_tables(res: dict) -> None:
    print(f"\nTable II: minimum training loss (x1e-3), mean ± sd over seeds [{res['loss_normalisation']}]")
    print(f"{'preset':<20}{'seeds x epochs':>16}{'ours':>18}{'paper':>16}")
    for k, v in res["table2"].items():
        pm = f"{v['paper_mean'] * 1e3:.2f} ± {v['paper_sd'] * 1e3:.2f}" if v["paper_mean"] is not None else "–"
        print(
            f"{k + ' ' + v['name']:<20}{str(v['n_seeds']) + ' x ' + str(v['epochs']):>16}"
            f"{v['mean'] * 1e3:>10.2f} ± {v['sd'] * 1e3:<5.2f}{pm:>16}"
        )
    print("\nTable III (simulation): DTW (x1e-1), mean ± sd over letters x 3 axes x seeds")
    print(f"{'model':<20}{'closed loop':>16}{'paper sim':>16}{'open loop':>16}")
    for k, v in res["table3_sim"].items():
        pm = f"{v['paper_mean'] * 10:.2f} ± {v['paper_sd'] * 10:.2f}" if v["paper_mean"] is not None else "–"
        print(
            f"{k + ' ' + v['name']:<20}{v['mean'] * 10:>9.3f} ± {v['sd'] * 10:<5.3f}{pm:>16}"
            f"{v['open_loop_mean'] * 10:>9.3f} ± {v['open_loop_sd'] * 10:<5.3f}"
        )
    for k, v in res["peers"].items():
        print(
            f"{k.upper() + ' peer':<20}{v['mean'] * 10:>9.3f} ± {v['sd'] * 10:<5.3f}{'–':>16}"
            f"{v['open_mean'] * 10:>9.3f} ± {v['open_sd'] * 10:<5.3f}   "
            f"(fit {v['fit_ms_per_letter']:.1f} ms + rollout {v['rollout_ms_per_letter']:.1f} ms per letter)"
        )
    print("\nSingle vs multi (per-letter DTW, Mann-Whitney U / Welch t):")
    for t in res["single_vs_multi"]:
        print(
            f"  {t['single']} vs {t['multi']}: {t['mean_single'] * 10:.3f} vs {t['mean_multi'] * 10:.3f} (x1e-1), "
            f"multi better: {t['multi_better']}, U = {t['mannwhitney_u']:.0f}, p = {t['mannwhitney_p']:.2g} "
            f"(one-sided {t['mannwhitney_p_multi_lower']:.2g}), Welch p = {t['welch_p']:.2g}"
        )
    if res.get("perturbation"):
        print(
            "\nPerturbation:",
            {
                k: {kk: (round(vv, 4) if isinstance(vv, float) else vv) for kk, vv in v["summary"].items()}
                for k, v in res["perturbation"]["modes"].items()
            },
        )
    print(f"\nreport: {res['report']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", default="ABCDEF", help="which presets (letters A-F)")
    ap.add_argument("--seeds", type=int, default=10, help="seeds per preset (paper: 10)")
    ap.add_argument("--epochs", type=int, default=10_000, help="epochs (paper: 10,000)")
    ap.add_argument("--lr", type=float, default=None, help="Adam learning rate (default: the project's)")
    ap.add_argument(
        "--activation",
        default="tanh",
        choices=["tanh", "leaky_relu"],
        help="tanh (the paper) or leaky_relu (the authors' released code)",
    )
    ap.add_argument("--data", default=str(PAPER_DATA), help="training data (default: the paper's Reachy letters)")
    ap.add_argument("--out", type=Path, default=Path("bench/out/table2_table3"))
    ap.add_argument("--reuse", action="store_true", help="skip presets whose run folder is already finished")
    ap.add_argument("--evaluate-only", action="store_true", help="no training: evaluate OUT/runs/* as they are")
    ap.add_argument("--no-dmp", action="store_true", help="leave out the DMP peer")
    ap.add_argument("--promp", action="store_true", help="add the ProMP peer")
    ap.add_argument("--backend-opt", action="append", default=[], help="sim option key=value (repeatable)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process")
    ap.add_argument("--json", type=Path, default=None, help="also copy evaluation.json here")
    a = ap.parse_args(argv)

    import torch

    torch.set_num_threads(a.threads)
    from cernet_cli import constants as K
    from cernet_cli.experiments.tables import EvaluateConfig, evaluate
    from cernet_cli.robot.registry import parse_options
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    if not Path(a.data).exists() and a.data != "builtin":
        print(f"no data at {a.data}; pass --data builtin or a dataset path", file=sys.stderr)
        return 2
    presets = [K.get_preset(p).id for p in a.presets]
    runs = [a.out / "runs" / p for p in presets]
    t0 = time.perf_counter()
    if not a.evaluate_only:
        for p, run in zip(presets, runs):
            lr = a.lr or K.LEARNING_RATE
            if a.reuse and finished(run, a.seeds, a.epochs, lr, a.activation):
                print(f"{p}: reusing {run}")
                continue
            t = time.perf_counter()
            r = train(
                TrainConfig(preset=p, seeds=a.seeds, epochs=a.epochs, activation=a.activation, rule=BPTTConfig(lr=lr)),
                a.data,
                out=run,
                progress=lambda d, l, b: (d % 500 == 0) and print(f"  {p} epoch {d}: best {b.min():.3e}", flush=True),
            )
            print(
                f"{p}: trained {a.seeds} x {a.epochs} in {time.perf_counter() - t:.0f} s, min loss {np.mean(r.min_loss):.3e}",
                flush=True,
            )
    runs = [r for r in runs if r.exists()]
    res = evaluate(
        runs,
        a.data,
        "sim",
        parse_options(a.backend_opt),
        a.out / "report",
        EvaluateConfig(
            dmp=not a.no_dmp,
            promp=a.promp,
            command="python bench/table2_table3.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        ),
        progress=lambda m: print("  " + m, flush=True),
    )
    res["bench_wall_s"] = round(time.perf_counter() - t0, 1)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text((a.out / "report" / "evaluation.json").read_text())
    print_tables(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
