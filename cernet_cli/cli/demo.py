"""`cernet demo`: the main job on the built-in defaults, one report folder at the end."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape

from cernet_cli.cli.common import JsonOpt, ThreadsOpt, console, friendly_errors, write_json
from cernet_cli.cli.common import out as stdout


def demo(
    out: Annotated[Path, typer.Option("--out", help="Report folder (report.md, summary.json, demo.rrd, model/).")] = Path(
        "runs/demo"
    ),
    preset: Annotated[
        Optional[str],
        typer.Option(
            "--preset",
            "-p",
            help="Model preset A-F (default C, single-large: the best letters for the demo's time; the paper's best is F).",
        ),
    ] = None,
    epochs: Annotated[Optional[int], typer.Option(help="Training epochs (default 2,000; the paper: 10,000).", min=1)] = None,
    seeds: Annotated[int, typer.Option(help="Seeds trained side by side; the best one is used.", min=1)] = 1,
    lr: Annotated[
        Optional[float], typer.Option(help="Adam learning rate (default 1.5e-2 for the short demo run, 3e-3 with --paper).")
    ] = None,
    trials: Annotated[int, typer.Option("--letter-trials", help="Recognition trials per letter.", min=1)] = 2,
    variation: Annotated[
        str, typer.Option(help="The simulated person's variation: none, low, human, high or a number.")
    ] = "human",
    data: Annotated[str, typer.Option(help="Training data: 'builtin' or a dataset file.")] = "builtin",
    letters: Annotated[Optional[str], typer.Option(help="Only these letters (e.g. 'abc'); default all.")] = None,
    paper: Annotated[
        bool,
        typer.Option("--paper", help="The paper's protocol: F, 10 seeds, 10,000 epochs, 10 trials per letter (hours on a CPU)."),
    ] = False,
    rerun: Annotated[
        str,
        typer.Option(help="Rerun recording: 'save' (<out>/demo.rrd), 'off', or a --rerun spec (save:PATH, connect:URL, ...)."),
    ] = "save",
    threads: ThreadsOpt = None,
    json_out: JsonOpt = None,
):
    """Train, generate every letter in closed loop, perturb, recognise, and write a report — on the
    simulator and the built-in alphabet, with no robot and no download.

    Example: [bold]cernet demo[/]  (a few minutes);  [bold]cernet demo --paper --out runs/paper[/]  (hours)
    """
    from cernet_cli.experiments.demo import DemoConfig, run_demo
    from cernet_cli.progress import Reporter

    with friendly_errors():
        from cernet_cli.compute import apply_threads

        apply_threads(0, threads)
        from cernet_cli.experiments.demo import demo_training
        from cernet_cli.training.config import from_options, paper_config

        given = {k: v for k, v in (("data", data), ("lr", lr), ("preset", preset), ("epochs", epochs)) if v is not None}
        training = from_options(base=paper_config() if paper else demo_training(), **given, **({} if paper else {"seeds": seeds}))
        kw = dict(out=out, letters=letters, variation=variation, rerun=rerun)
        cfg = DemoConfig(train=training, trials=10 if paper else trials, **kw)
        note = load_note(*_load())
        if note:
            console.print(note)
        summary = run_demo(cfg, reporter=Reporter(console))
        g, i = summary["generate"]["dtw"], summary["infer"]
        stdout.print(f"closed-loop DTW {10 * g['mean']:.3f} ± {10 * g['sd']:.3f} (x1e-1)")
        stdout.print(
            f"recognition Top-1 {i['top1']:.2f}, Top-2 {i['top2']:.2f} ({i['trials']} trials); {summary['wall_s']:.0f} s"
        )
        write_json(json_out, summary)
        stdout.print("[bold green]report:[/]")
        stdout.print(escape(summary["report"]), soft_wrap=True)


def _load() -> tuple[float, int]:
    import os

    try:
        return os.getloadavg()[0], os.cpu_count() or 1
    except OSError:
        return 0.0, os.cpu_count() or 1


def load_note(load: float, cores: int) -> str | None:
    """What a busy machine does to the demo's time, said before it starts (None on a free one)."""
    if load <= cores - 1:
        return None
    return (
        f"[yellow]busy machine[/]: load average {load:.1f} on {cores} core(s). The demo trains one seed on "
        "one thread: it needs one free core (75 s of training, 92 s in all, measured beside one other job on "
        "2 cores); with every core taken it stretches about in proportion to the load (the training ETA "
        "below says by how much)."
    )
