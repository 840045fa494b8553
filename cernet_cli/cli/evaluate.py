"""`cernet evaluate`: the paper's Table II, Table III (simulation) and figures from trained runs."""

from __future__ import annotations

import enum
import shlex
import sys
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.table import Table

from cernet_cli.cli.common import (
    BackendOpt,
    BackendOptsOpt,
    JsonOpt,
    check_output_dir,
    console,
    friendly_errors,
    output_folder,
    ranged,
    write_json,
)
from cernet_cli.cli.common import out as stdout
from cernet_cli.progress import heartbeat
from cernet_cli.run_layout import seed_configs


class PerturbKind(str, enum.Enum):
    offset = "offset"
    push = "push"
    none = "none"


def expand_runs(paths: list[Path]) -> list[Path]:
    """Run folders as given; a folder holding run folders (e.g. runs/ with A..F) stands for them."""
    found: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir() and not seed_configs(p):
            subs = sorted(d for d in p.iterdir() if d.is_dir() and seed_configs(d))
            if not subs:
                raise FileNotFoundError(f"{p}: neither a run folder (seed_*.json) nor a folder of run folders")
            found += subs
        else:
            found.append(p)
    return found


def evaluate(
    runs: Annotated[
        Optional[list[Path]], typer.Argument(help="More run folders (so `--runs runs/A runs/B ...` works).", show_default=False)
    ] = None,
    runs_opt: Annotated[
        Optional[list[Path]],
        typer.Option(
            "--runs", "-r", help="Run folder of one preset from `cernet train` (several seeds), or a folder of such folders."
        ),
    ] = None,
    data: Annotated[
        str, typer.Option("--data", "-d", help="The training data the runs learnt: 'builtin' or a dataset path.")
    ] = "builtin",
    backend: BackendOpt = "sim",
    backend_opt: BackendOptsOpt = None,
    out: Annotated[Path, typer.Option("--out", help="Report folder: report.md, the PNG figures, evaluation.json.")] = Path(
        "reports/evaluate"
    ),
    dmp: Annotated[bool, typer.Option("--dmp/--no-dmp", help="The DMP peer (one DMP per letter, movement-primitives).")] = True,
    promp: Annotated[
        bool, typer.Option("--promp/--no-promp", help="Also a ProMP peer (fitted by EM, ~0.1 s per letter).")
    ] = False,
    dmp_weights: Annotated[int, typer.Option(help="Basis functions per axis of the DMP/ProMP peers.", min=2)] = 30,
    perturb_kind: Annotated[
        PerturbKind,
        typer.Option(
            "--perturb",
            help="Disturbance of the perturbation figure: offset (added to the observation, as in the paper), push (moves the arm) or none.",
        ),
    ] = PerturbKind.offset,
    perturb_size: Annotated[float, typer.Option(help="Disturbance size (m).", **ranged("metres", True))] = 0.03,
    perturb_direction: Annotated[str, typer.Option(help="Disturbance direction: x, -y, z ... or 'dx,dy,dz'.")] = "x",
    json_out: JsonOpt = None,
):
    """Evaluate trained runs: Table II (minimum loss), Table III (closed-loop DTW through the
    backend, paper convention), single vs multi tests, DMP peer, figures and a Markdown report.

    Example: [bold]cernet evaluate --runs runs/A runs/B runs/C runs/D runs/E runs/F --data builtin --backend sim --out reports/eval --json reports/eval.json[/]

    Each run folder holds one preset (e.g. `cernet train --preset F --seeds 10 --out runs/F`);
    every seed generates every letter in closed loop (measured positions fed back).
    """
    from cernet_cli.experiments.tables import EvaluateConfig
    from cernet_cli.experiments.tables import evaluate as evaluate_api
    from cernet_cli.metrics.recovery import Perturbation
    from cernet_cli.robot.registry import parse_options

    with friendly_errors(), ExitStack() as held:
        check_output_dir(out)  # before the work: a folder (a device, FIFO or file is refused)
        held.enter_context(output_folder(out, "the evaluate report folder"))  # one command writes it at a time
        dirs = expand_runs(list(runs_opt or []) + list(runs or []))
        if not dirs:
            raise typer.BadParameter("give at least one run folder: --runs runs/F (or a folder of run folders)")
        copies = training_copies_of(dirs, data)
        p = None if perturb_kind == PerturbKind.none else Perturbation(perturb_kind.value, perturb_size, perturb_direction)
        command = "cernet " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv else None
        with heartbeat("evaluate: starting", console=console) as say:

            def progress(msg):  # each step by name; a plain line every ~10 s when not a terminal
                say(f"evaluate: {msg}")

            res = evaluate_api(
                dirs,
                data,
                backend,
                parse_options(backend_opt),
                out,
                EvaluateConfig(
                    dmp=dmp, promp=promp, dmp_weights=dmp_weights, perturb=p is not None, perturbation=p, command=command
                ),
                progress=progress,
            )
        res["training_copies"] = copies
        show(res)
        console.print("report:", escape(str(res["report"])), soft_wrap=True)
        write_json(json_out, res)


def training_copies_of(dirs: list[Path], data) -> dict:
    """Per run folder, how many takes of ``data`` are (near-)copies of its model's training takes
    (data.provenance.training_copies); one line for each different count."""
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.data.provenance import training_copies
    from cernet_cli.model.memory import load_model
    from cernet_cli.training.runs import load_run

    out, said = {}, set()
    with heartbeat("evaluate: comparing the data with each run's training takes", console=console, start=True):
        for d in dirs:
            load_run(d)  # a folder that is no run is refused in the evaluation's words, before any model loads
        takes = load_dataset(data).trajectories
        for d in dirs:
            found = training_copies(load_model(d), takes)
            out[str(d)] = None if found is None else {"n": found.n, "of": len(found.of), "tolerance_m": found.tolerance_m}
            line = (
                None
                if found is None
                else found.line("takes of --data", "the scores below measure how well it keeps what it learnt, not new takes")
            )
            if line and line not in said:
                said.add(line)
                console.print(f"{escape(d.name)}: {escape(line)}", soft_wrap=True, highlight=False)
    return out


def show(res: dict) -> None:
    from cernet_cli.experiments.fidelity import yardstick

    t = Table(title="Table II: minimum training loss (x1e-3)  |  Table III: DTW in simulation (x1e-1)")
    for c in ("preset", "seeds", "loss ours", "loss paper", "DTW closed loop", "DTW paper", "DTW open loop"):
        t.add_column(c, justify="left" if c == "preset" else "right")
    for k, v in res["table2"].items():
        d = res["table3_sim"].get(k, {})

        def pm(m, s, f):
            return "–" if m is None else f"{m * f:.2f} ± {s * f:.2f}"

        t.add_row(
            k,
            str(v["n_seeds"]),
            pm(v["mean"], v["sd"], 1e3),
            pm(v["paper_mean"], v["paper_sd"], 1e3),
            pm(d.get("mean"), d.get("sd"), 10),
            pm(d.get("paper_mean"), d.get("paper_sd"), 10),
            pm(d.get("open_loop_mean"), d.get("open_loop_sd"), 10),
        )
    for k, v in res["peers"].items():
        t.add_row(
            f"{k.upper()} peer",
            "–",
            "–",
            "–",
            f"{v['mean'] * 10:.2f} ± {v['sd'] * 10:.2f}",
            "–",
            f"{v['open_mean'] * 10:.2f} ± {v['open_sd'] * 10:.2f}",
        )
    stdout.print(t)
    for k, v in res["table3_sim"].items():  # simulation: a safety stop fails that letter, the rest go on
        for f in v.get("failed", []):
            stdout.print(
                f"[yellow]failed[/] {k} seed {f['seed']} letter {f['letter']!r} (left out of the means): {escape(f['reason'])}"
            )
    if (res.get("perturbation") or {}).get("failed"):
        stdout.print(f"[yellow]failed[/] perturbation run: {escape(res['perturbation']['failed'])}")
    for k, f in (res.get("fidelity") or {}).items():
        stdout.print(
            f"{k}: memory fidelity {f['ratio']:.2f} (median DTW x1e-1 regeneration "
            f"{f['regeneration_median'] * 10:.3f} / {f['spread_median'] * 10:.3f} to {f['against']}{yardstick(f)})"
        )
    for s in res["single_vs_multi"]:
        stdout.print(
            f"{s['single']} vs {s['multi']}: multi {'better' if s['multi_better'] else 'worse'} "
            f"({s['mean_single'] * 10:.3f} vs {s['mean_multi'] * 10:.3f} x1e-1), Mann-Whitney U "
            f"{s['mannwhitney_u']:.0f} p {s['mannwhitney_p']:.2g}, Welch p {s['welch_p']:.2g}"
        )
