"""Recognition as the paper measured it (Sec. 4.4): the arm moved along each of the 26 training
letters, 10 trials each (260 a model), the network infers the class online; Top-1 / Top-2 at the
end against the paper's 68 % / 81 %, and its confidence test (Mann-Whitney U on the final
reconstruction error of the Top-1-correct, Top-2-correct and incorrect groups).

    python bench/paper_recognition.py --run runs/paper_bptt/F_bptt [--backend mujoco] [--seeds 1,2,...]

Every number comes from the CLI a user runs, one call per seed and way of inferring:
``cernet infer --model RUN --seed S --backend B --letter-trials 10 --variation none`` (the
backend's simulated person moves the compliant arm along the training letter itself, as the paper's
experimenter did), with
  defaults   nothing else: the tool's own recogniser (synthesis, calibrated confidence);
  release    ``--settings release``: the authors' released rule (cernet_cli/inference/release.py: past reconstruction
             over the whole past, 15 iterations a step, the local C step on raw C, C0 = 0.05 N(0,1));
  paper      ``--settings paper``: the paper's text (sgd on raw C, alpha_c 2.5e-2, W 50).
The paper ran one model (its best F); this runs every seed of the run and gives the mean, the spread
and the seed with the lowest training loss. Each call's JSON is kept in ``<run>/../_eval/recognition/``
(a call that has its JSON is not made again); the compact results go to
``bench/results/paper_protocol/recognition.{json,md}``.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from cernet_cli import constants as K
from cernet_cli.files import write_json, write_text
from cernet_cli.training.runs import load_run

OUT = Path(__file__).resolve().parent / "results" / "paper_protocol"
WAYS = {"defaults": [], "release": ["--settings", "release"], "paper": ["--settings", "paper"]}


def one(run: Path, seed: int, way: str, backend: str, work: Path, trials: int) -> dict:
    js = work / f"{run.name}.seed{seed:02d}.{way}.{backend}.x{trials}.json"
    if not js.exists():
        cmd = [sys.executable, "-c", "from cernet_cli.cli import main; main()", "infer", "--model", str(run)]
        cmd += ["--seed", str(seed), "--backend", backend, "--letter-trials", str(trials), "--variation", "none"]
        cmd += [*WAYS[way], "--json", str(js)]
        print("$", " ".join(cmd[3:]), flush=True)
        subprocess.run(cmd, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return json.loads(js.read_text())


def summary(res: dict) -> dict:
    conf = res.get("confidence") or {}
    mw = conf.get("mann_whitney_u") or {}
    cal = (res.get("calibration") or [{}])[-1]
    return {
        "top1": res["top1"],
        "top2": res["top2"],
        "dtw_nn_top1": res["dtw_nn"][-1]["top1"],
        "trials": res["trials"],
        "wall_s": res["wall_s"],
        "ece": cal.get("ece"),
        "auroc": cal.get("auroc"),
        "accuracy_vs_fraction": {f"{r['fraction']:.2f}": r["top1"] for r in res["accuracy_vs_fraction"]},
        "groups_n": {k: v["n"] for k, v in (conf.get("groups") or {}).items()},
        "mann_whitney": {k: {"U": v["U"], "p": v["p"]} for k, v in mw.items() if v.get("enough")},
    }


def _pm(v) -> str:
    v = np.asarray([x for x in v if x is not None], float)
    return f"{v.mean():.3f} ± {v.std(ddof=1):.3f}" if v.size > 1 else (f"{v.mean():.3f}" if v.size else "–")


def markdown(rows: dict, meta: dict) -> str:
    lines = [
        f"# Recognition as the paper measured it: {meta['generated']} (commit {meta['commit']})",
        "",
        f"Run `{meta['run']}` ({meta['preset']}, {len(meta['seeds'])} seeds), the arm on `{meta['backend']}` moved along each",
        f"training letter, {meta['trials']} trials a letter (`python bench/paper_recognition.py`; each number from",
        "`cernet infer --model RUN --seed S --backend B --letter-trials 10 --variation none` plus the way's options).",
        f"The paper (one model, its best F, on Reachy): Top-1 {K.PAPER_TOP1:.2f}, Top-2 {K.PAPER_TOP2:.2f}.",
        "",
        "| way | Top-1 at 100 %, mean ± sd over seeds | Top-2 | best-loss seed Top-1 / Top-2 | Top-1 at 25 / 50 / 75 % | DTW-1NN Top-1 | ECE at 100 % |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    best = meta["best_seed"]
    for way, per in rows.items():
        ss = list(per.values())
        b = per.get(str(best))
        early = " / ".join(_pm([s["accuracy_vs_fraction"].get(f) for s in ss]).split(" ±")[0] for f in ("0.25", "0.50", "0.75"))
        bcell = f"{b['top1']:.3f} / {b['top2']:.3f}" if b else "–"
        lines.append(
            f"| {way} | {_pm([s['top1'] for s in ss])} | {_pm([s['top2'] for s in ss])} | {bcell} | {early} | "
            f"{_pm([s['dtw_nn_top1'] for s in ss])} | {_pm([s['ece'] for s in ss])} |"
        )
    lines += ["", "The paper's confidence test, per way: the seeds where each group held enough trials, and the"]
    lines += ["median p of each comparison (paper: Top-1 vs Top-2 p = 0.00019, Top-1 vs incorrect p < 1e-8):", ""]
    for way, per in rows.items():
        tests: dict = {}
        for s in per.values():
            for k, v in s["mann_whitney"].items():
                tests.setdefault(k, []).append(v["p"])
        cells = [f"{k}: {len(v)} seeds, median p {np.median(v):.2g}" for k, v in tests.items()]
        lines.append(f"- {way}: " + ("; ".join(cells) if cells else "no seed had 5 trials in two groups"))
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, required=True, help="a finished run folder (the paper: F)")
    default = "mujoco" if importlib.util.find_spec("mujoco") else "sim"
    ap.add_argument("--backend", default=default, help=f"where the arm is moved (default here: {default})")
    ap.add_argument("--seeds", help="comma-separated (default: every seed of the run)")
    ap.add_argument("--ways", default=",".join(WAYS), help=f"of {', '.join(WAYS)}")
    ap.add_argument("--trials", type=int, default=10, help="trials a letter (the paper: 10)")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    run = load_run(a.run)
    seeds = [int(s) for s in a.seeds.split(",")] if a.seeds else list(run.seeds)
    best = run.seeds[int(np.argmin(run.min_loss))]
    work = a.run.parent / "_eval" / "recognition"
    work.mkdir(parents=True, exist_ok=True)
    print(f"load {os.getloadavg()[0]:.2f}", flush=True)
    rows: dict = {}
    for way in a.ways.split(","):
        for s in seeds:
            rows.setdefault(way, {})[str(s)] = summary(one(a.run, s, way, a.backend, work, a.trials))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip() or "?"
    meta = {
        "generated": datetime.date.today().isoformat(),
        "commit": commit,
        "run": str(a.run),
        "preset": run.preset,
        "seeds": seeds,
        "best_seed": best,
        "backend": a.backend,
        "trials": a.trials,
    }
    write_json(a.out / "recognition.json", {**meta, "ways": rows})
    md = markdown(rows, meta)
    write_text(a.out / "recognition.md", md)
    print(md)
    print(f"load after {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
