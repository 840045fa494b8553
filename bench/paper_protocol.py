"""The paper's protocol from `cernet sweep` folders: evaluate every finished run, and write the
compact results that can be committed (one JSON file and one Markdown table per rule).

    # the grid (resumable: re-run the same command after a stop, on any machine the folder is on)
    OMP_NUM_THREADS=1 nohup nice -n 10 cernet sweep --engine local --preset A,D,B,E,C,F --rule bptt \\
        --seeds 10 --first-seed 1 --epochs 10000 --save-every 250 \\
        --data ../shared/data/reachy_alphabet_26x100x3.npy --out runs/paper_bptt &
    cernet sweep --status runs/paper_bptt                       # what is finished, in flight, left
    python bench/paper_protocol.py --sweep runs/paper_bptt      # -> bench/results/paper_protocol/

For each run of the sweep that trained all its epochs, ``cernet evaluate RUN --data PAPER
--backend B --no-dmp --perturb none`` (B: mujoco where it is installed, which also gives the
kinematic simulator's column, else sim) writes its evaluation into ``<sweep>/_eval/`` (kept out of
the repository beside the checkpoints; an evaluated run is not evaluated again). Then, per rule,
``bench/results/paper_protocol/<rule>.json`` and ``<rule>.md``: per preset the run's state
(finished, or where ``cernet sweep --status`` says it is), Table II (minimum loss per seed, this
project's normalisation, and the released one for the release rule), Table III (DTW x1e-1 closed
loop, open loop beside it, on sim and on the physics body where evaluated; mean +- sd over letters x
axes x seeds, per seed and per letter), and the paper's single-vs-multi tests (Mann-Whitney U on
per-letter DTW, one value per letter and seed) for every size whose two presets are finished.
Nothing in these files comes from a run shorter than the sweep's epochs.

The screening step (paper Sec. 4.3: "all 60 trained network instances were first evaluated in
simulation to verify closed-loop prediction stability across the full set of 26 alphabet
characters"; four presets, B C E F, went on to the robot): every seed of every finished run draws
the 26 letters in closed loop on the kinematic simulator (``sim``), and a letter counts as drawn
stably when the loop finished it (no safety stop, no NaN) and the path's DTW-nearest training
letter is the letter itself (legible: closer to its own letter than to any other). A network
passes when all 26 are. The physics column is then given again over the networks that passed,
for the paper's four presets (cached in ``<sweep>/_eval/<run>.screen.json``).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA  # noqa: E402

from cernet_cli import constants as K  # noqa: E402
from cernet_cli.files import write_json, write_text  # noqa: E402
from cernet_cli.run_layout import CONFIG_GLOB  # noqa: E402
from cernet_cli.training.sweep import sweep_status  # noqa: E402

PAIRS = (("A", "D"), ("B", "E"), ("C", "F"))  # single vs multi of the same size (paper Sec. 4.2)
OUT = Path(__file__).resolve().parent / "results" / "paper_protocol"


def evaluate(run: Path, work: Path, backend: str) -> dict:
    js = work / f"{run.name}.json"
    if not js.exists():
        cmd = [sys.executable, "-c", "from cernet_cli.cli import main; main()", "evaluate", str(run), "--data", str(PAPER_DATA)]
        cmd += ["--backend", backend, "--no-dmp", "--perturb", "none", "--out", str(work / run.name), "--json", str(js)]
        subprocess.run(cmd, check=True)
    return json.loads(js.read_text())


def _column(dtw, letters, open_mean, open_sd, failed=()) -> dict:
    """Table III of one run on one backend: closed loop (per seed, per letter) and open loop."""
    d = np.asarray(dtw, dtype=float)  # (seeds, letters, axes) m, closed loop
    return {
        "closed_mean": float(d.mean()),
        "closed_sd": float(d.std(ddof=1)),
        "open_mean": open_mean,
        "open_sd": open_sd,
        "per_seed": [float(v) for v in d.mean((1, 2))],
        "per_letter": dict(zip(letters, (float(v) for v in d.mean((0, 2))))),
        "per_letter_seed": d.mean(2).round(6).tolist(),  # (seeds, letters): the single-vs-multi test's values
        "failed": list(failed),
    }


def columns(ev: dict, preset: str) -> tuple[dict | None, dict | None]:
    """(sim, physics) columns of one evaluation. On a physics backend ``cernet evaluate`` puts the
    physics body's closed loop in table3_sim and the kinematic simulator's beside it in
    table3_physics; the open loop (the model's own regeneration, no arm) is the same for both."""
    t = (ev.get("table3_sim") or {}).get(preset)
    if not t:
        return None, None
    ph = ((ev.get("table3_physics") or {}).get("presets") or {}).get(preset)
    if ph is None:  # evaluated on the kinematic simulator alone
        return _column(t["dtw"], t["letters"], t["open_loop_mean"], t["open_loop_sd"], t.get("failed", ())), None
    sim = _column(ph["kinematic_dtw"], t["letters"], t["open_loop_mean"], t["open_loop_sd"])
    physics = _column(t["dtw"], t["letters"], ph["physics_open_mean"], ph["physics_open_sd"], t.get("failed", ()))
    return sim, physics


def screen(run: Path, work: Path) -> dict:
    """The screening step for one run folder: per seed, which letters the closed loop on the
    kinematic simulator drew stably (finished and DTW-nearest its own training letter)."""
    js = work / f"{run.name}.screen.json"
    if js.exists():
        return json.loads(js.read_text())
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.data.truth import truth_array
    from cernet_cli.experiments.tables import closed_loop_going_on
    from cernet_cli.metrics.dtw import nearest_letters
    from cernet_cli.model.memory import load_model
    from cernet_cli.robot.loop import session
    from cernet_cli.robot.registry import make_backend
    from cernet_cli.training.runs import load_run

    ds = load_dataset(PAPER_DATA).first_per_class()
    seeds = []
    be = make_backend("sim", {})
    with session(be):
        for s in load_run(run).seeds:
            mem = load_model(run, seed=s)
            labels = [c for c in mem.classes if c in ds.classes]
            ref = truth_array(ds, labels, mem.steps)
            failed: list = []
            observed = closed_loop_going_on(mem, be, labels, failed, seed=s)
            finished = np.isfinite(observed).all(axis=(1, 2))
            nearest = ["" for _ in labels]
            margin = [float("nan") for _ in labels]  # DTW to its own letter / to the nearest other
            if finished.any():
                got, D = nearest_letters(observed[finished], ref, labels)
                for j, i in enumerate(np.flatnonzero(finished)):
                    nearest[i] = got[j]
                    others = np.delete(D[j], i)
                    margin[i] = float(D[j, i] / others.min())
            stable = [bool(f and n == c) for f, n, c in zip(finished, nearest, labels)]
            seeds.append(
                {
                    "seed": int(s),
                    "passes": all(stable) and len(stable) == 26,
                    "stable": int(sum(stable)),
                    "letters": labels,
                    "unstable": [c for c, ok in zip(labels, stable) if not ok],
                    "read_as": {c: n for c, n, ok in zip(labels, nearest, stable) if not ok},
                    "margin": [round(m, 4) for m in margin],
                    "safety_stops": failed,
                }
            )
    res = {"run": run.name, "backend": "sim", "seeds": seeds}
    write_json(js, res, indent=1)
    return res


def _screened(column: dict | None, seeds: list[int], passing: list[int]) -> dict | None:
    """A Table III column over the networks that passed the screening only."""
    if not column or not passing:
        return None
    keep = [seeds.index(s) for s in passing if s in seeds]
    d = np.asarray(column["per_letter_seed"], float)[keep]
    return {"seeds": passing, "closed_mean": float(d.mean()), "closed_sd": float(d.std(ddof=1)) if d.size > 1 else 0.0}


def _seed_losses(run: Path, key: str) -> list[float] | None:
    vals = [json.loads(p.read_text()).get(key) for p in sorted(run.glob(CONFIG_GLOB)) if p.stem[5:].isdigit()]
    return [float(v) for v in vals] if vals and all(isinstance(v, (int, float)) for v in vals) else None


def collect(sweep: Path, backend: str) -> dict:
    """{rule: {preset: result}} of one sweep folder."""
    st = sweep_status(sweep)
    work = sweep / "_eval"
    out: dict = {}
    for r in st["runs"]:
        rule = "release" if r["rule"] in ("release", "reference") else r["rule"]
        row: dict = {"run": r["run"], "state": r["state"], "epochs_done": r["epoch"], "epochs": r["epochs"]}
        if r["state"] == "finished":
            ev = evaluate(sweep / r["run"], work, backend)
            t2 = ev["table2"][r["preset"]]
            row.update(seeds=t2["seeds"], best_epoch=t2["best_epoch"], min_loss=t2["min_loss"])
            row["min_loss_released"] = _seed_losses(sweep / r["run"], "min_loss_released")
            row["sim"], row["physics"] = columns(ev, r["preset"])
            row["evaluated_on"] = ev.get("backend")
            sc = screen(sweep / r["run"], work)
            passing = [x["seed"] for x in sc["seeds"] if x["passes"]]
            row["screening"] = {
                "backend": sc["backend"],
                "passing": passing,
                "n": len(sc["seeds"]),
                "stable_letters": {str(x["seed"]): x["stable"] for x in sc["seeds"]},
                "unstable": {str(x["seed"]): x["read_as"] for x in sc["seeds"] if x["unstable"]},
                "worst_margin": max((m for x in sc["seeds"] for m in x["margin"] if m == m), default=None),
            }
            row["physics_screened"] = _screened(row["physics"], row["seeds"], passing)
        out.setdefault(rule, {})[r["preset"]] = row
    return out


def tests(rows: dict) -> list[dict]:
    from scipy.stats import mannwhitneyu

    found = []
    for s, m in PAIRS:
        for col in ("sim", "physics"):
            a, b = (rows.get(p, {}).get(col) for p in (s, m))
            if not a or not b:
                continue
            x, y = np.ravel(a["per_letter_seed"]), np.ravel(b["per_letter_seed"])
            two, one = mannwhitneyu(x, y), mannwhitneyu(y, x, alternative="less")
            found.append(
                {
                    "column": col,
                    "single": s,
                    "multi": m,
                    "mean_single": float(x.mean()),
                    "mean_multi": float(y.mean()),
                    "multi_better": bool(y.mean() < x.mean()),
                    "u": float(two.statistic),
                    "p_two_sided": float(two.pvalue),
                    "p_multi_lower": float(one.pvalue),
                    "n": [int(x.size), int(y.size)],
                }
            )
    return found


def _pm(v, scale=1.0, nd=3) -> str:
    v = np.asarray(v, float) * scale
    return f"{v.mean():.{nd}f} ± {v.std(ddof=1) if v.size > 1 else 0.0:.{nd}f}"


def markdown(rule: str, rows: dict, found: list[dict], meta: dict) -> str:
    lines = [
        f"# The paper's protocol, rule {rule}: {meta['generated']} (commit {meta['commit']})",
        "",
        f"Paper data, 10 seeds x {meta['epochs']:,} epochs per preset, `cernet sweep` then `python bench/paper_protocol.py`",
        f"(evaluated with `cernet evaluate --backend {meta['backend']}`). A preset not finished says where its run is;",
        "nothing here comes from a shorter run.",
        "",
        "| preset | state | min loss ×10⁻³ (ours) | paper ×10⁻³ | DTW sim closed ×10⁻¹ | open | paper sim | DTW physics closed | open |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for p in "ABCDEF":
        r = rows.get(p)
        if r is None:
            continue
        pl, pd = K.PAPER_MIN_LOSS_E3[p], K.PAPER_DTW_SIM_E1[p]
        if r["state"] != "finished":
            lines.append(
                f"| {p} | {r['state']} at epoch {r['epochs_done']:,} | – | {pl[0]:.2f} ± {pl[1]:.2f} | – | – | {pd[0]:.2f} ± {pd[1]:.2f} | – | – |"
            )
            continue
        sim, phy = r["sim"], r["physics"]
        cells = [_pm(r["min_loss"], 1e3), f"{pl[0]:.2f} ± {pl[1]:.2f}"]
        cells += (
            [f"{10 * sim['closed_mean']:.3f} ± {10 * sim['closed_sd']:.3f}", f"{10 * sim['open_mean']:.3f}"]
            if sim
            else ["–", "–"]
        )
        cells += [f"{pd[0]:.2f} ± {pd[1]:.2f}"]
        cells += (
            [f"{10 * phy['closed_mean']:.3f} ± {10 * phy['closed_sd']:.3f}", f"{10 * phy['open_mean']:.3f}"]
            if phy
            else ["–", "–"]
        )
        lines.append(f"| {p} | finished | " + " | ".join(cells) + " |")
    if found:
        lines += ["", "Single vs multi (per-letter DTW, one value per letter and seed; `scipy.stats.mannwhitneyu`):", ""]
        lines += ["| column | pair | mean single / multi ×10⁻¹ | multi better | U | p two-sided | p one-sided (multi lower) |"]
        lines += ["|---|---|---:|---|---:|---:|---:|"]
        for t in found:
            lines.append(
                f"| {t['column']} | {t['single']}–{t['multi']} | {10 * t['mean_single']:.3f} / {10 * t['mean_multi']:.3f} | "
                f"{'yes' if t['multi_better'] else 'no'} | {t['u']:.0f} | {t['p_two_sided']:.2g} | {t['p_multi_lower']:.2g} |"
            )
    screened = [(p, rows[p]) for p in "ABCDEF" if p in rows and rows[p].get("screening")]
    if screened:
        lines += [
            "",
            "Screening (paper Sec. 4.3): every network draws the 26 letters in closed loop on `sim`; a letter is drawn",
            "stably when the loop finished it and its DTW-nearest training letter is itself. Networks passing (of the seeds),",
            "letters drawn stably per network (min–max), the worst ratio of a path's DTW to its own letter over that to the",
            "nearest other letter (< 1: legible), and the physics column again over the networks that passed:",
            "",
        ]
        lines += [
            "| preset | networks passing | stable letters | worst DTW ratio own/other | DTW physics closed ×10⁻¹, passing only (sd over letters × seeds, axes averaged) |"
        ]
        lines += ["|---|---:|---:|---:|---:|"]
        for p, r in screened:
            sc, ph = r["screening"], r.get("physics_screened")
            st = list(sc["stable_letters"].values())
            cell = f"{10 * ph['closed_mean']:.3f} ± {10 * ph['closed_sd']:.3f} (n={len(ph['seeds'])})" if ph else "–"
            wm = f"{sc['worst_margin']:.2f}" if sc["worst_margin"] is not None else "–"
            lines.append(f"| {p} | {len(sc['passing'])} / {sc['n']} | {min(st)}–{max(st)} | {wm} | {cell} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep", nargs="+", type=Path, required=True)
    default = "mujoco" if importlib.util.find_spec("mujoco") else "sim"
    ap.add_argument("--backend", default=default, help=f"where the runs are evaluated (default here: {default})")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip() or "?"
    results: dict = {}
    for sweep in a.sweep:
        for rule, rows in collect(sweep, a.backend).items():
            results.setdefault(rule, {}).update(rows)
    for rule, rows in results.items():
        meta = {
            "generated": datetime.date.today().isoformat(),
            "commit": commit,
            "backend": a.backend,
            "epochs": max(r["epochs"] for r in rows.values()),
            "sweeps": [str(s) for s in a.sweep],
        }
        found = tests(rows)
        write_json(a.out / f"{rule}.json", {**meta, "presets": rows, "single_vs_multi": found})
        md = markdown(rule, rows, found, meta)
        write_text(a.out / f"{rule}.md", md)
        print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
