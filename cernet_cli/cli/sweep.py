"""`cernet sweep`: a grid of training runs on Ray (or one after the other here), resumable."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape

from cernet_cli.cli.common import JsonOpt, check_output_dir, console, friendly_errors, write_json
from cernet_cli.progress import StepProgress


class Engine(str, enum.Enum):
    ray = "ray"
    local = "local"


def build_grid(grid_file: Optional[Path], flags: dict, sets: list[str]) -> tuple[dict, dict]:
    """(grid, settings): the TOML file's keys, then the flags given, then --set KEY=V1,V2.
    ``data`` and ``save_every`` of the file are settings of the sweep, not grid axes."""
    from cernet_cli.training.sweep import SETTINGS, check_settings, load_grid, parse_values

    grid = load_grid(grid_file) if grid_file else {}
    settings = check_settings({k: grid.pop(k) for k in SETTINGS if k in grid})  # data = 5: refused here
    for key, text in flags.items():
        if text is not None:
            grid[key] = parse_values(text) if isinstance(text, str) else text
    for item in sets:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise typer.BadParameter(f"--set wants KEY=V1,V2,..., got {item!r}")
        grid[key.strip().replace("-", "_")] = parse_values(text)
    if "preset" in grid:
        grid["preset"] = [str(p) for p in grid["preset"]] if isinstance(grid["preset"], list) else str(grid["preset"])
    return grid, settings


def _progress(bar: StepProgress):
    """The live line: runs finished / all (ETA from the mean so far), then done / running / failed."""

    def on_change(res) -> None:
        c = res.counts()
        bar.update(
            c["done"] + c["failed"] + c["skipped"],
            info=f"done {c['done']}, running {c['running']}, failed {c['failed']}, skipped {c['skipped']}",
        )

    return on_change


def sweep(
    grid_file: Annotated[
        Optional[Path],
        typer.Option(
            "--grid",
            "-g",
            help="A TOML grid: keys preset, rule, lr, seeds, epochs, any train option (a value or a list), data, save_every.",
        ),
    ] = None,
    preset: Annotated[Optional[str], typer.Option("--preset", "-p", help="Presets, comma-separated: A,B,C,D,E,F.")] = None,
    rule: Annotated[Optional[str], typer.Option(help="Rules, comma-separated: bptt,release.")] = None,
    lr: Annotated[Optional[str], typer.Option(help="Learning rates of the bptt rule, comma-separated: 3e-3,1e-2.")] = None,
    seeds: Annotated[Optional[int], typer.Option(help="Seeds per run (trained batched inside one task).", min=1)] = None,
    first_seed: Annotated[Optional[int], typer.Option(help="Seed of each run's first network.")] = None,
    epochs: Annotated[Optional[str], typer.Option(help="Epochs, comma-separated for several.")] = None,
    set_: Annotated[
        Optional[list[str]],
        typer.Option(
            "--set",
            "-s",
            help="Any train option as an axis, KEY=V1,V2 (repeatable): truncate=10,20, schedule=cosine, augment=human, activation=tanh,leaky_relu, alpha_x_decay=true,false ...",
        ),
    ] = None,
    data: Annotated[
        Optional[str], typer.Option("--data", "-d", help="'builtin' or a dataset path (default: the grid file's, else builtin).")
    ] = None,
    out: Annotated[
        Path, typer.Option("--out", help="Sweep folder: one run folder per run, and sweep.json (every run's status).")
    ] = Path("runs/sweep"),
    engine: Annotated[
        Engine,
        typer.Option(
            help="ray: Ray tasks, one per core (pip install 'cernet\\[sweep]') | local: one run after the other in this process."
        ),
    ] = Engine.ray,
    workers: Annotated[Optional[int], typer.Option(help="Local Ray: tasks at once (default: every core).", min=1)] = None,
    address: Annotated[
        Optional[str],
        typer.Option(
            help="An existing Ray cluster (default RAY_ADDRESS; none: a local Ray). cernet must be installed on its nodes."
        ),
    ] = None,
    save_every: Annotated[
        Optional[int],
        typer.Option(
            help="Checkpoints and resume state every N epochs inside each run (default 500; a kill loses at most N epochs of a run).",
            min=1,
        ),
    ] = None,
    gpus_per_task: Annotated[float, typer.Option(help="Ray: GPUs per task (runs on cuda); 0 = CPU.", min=0)] = 0.0,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite",
            help="Train again a run folder that holds a cernet run this sweep did not write (only its run files are removed; a folder holding anything else is never touched).",
        ),
    ] = False,
    status: Annotated[
        Optional[Path],
        typer.Option(
            "--status",
            help="Print where the sweep in this folder stands (each run finished, in flight, stopped at its epoch, left or failed; the time left at the rates its runs measured) and exit: trains nothing. Works on a copy of the folder on another machine.",
        ),
    ] = None,
    json_out: JsonOpt = None,
):
    """Train a grid of runs (presets x rule x lr x any train option), each an ordinary run folder
    that [bold]cernet evaluate --runs OUT[/] reads. Re-running the same sweep skips finished runs and
    goes on with unfinished ones from their last checkpoint (a kill loses at most --save-every
    epochs of each run in flight); a failed run is reported and the others go on.

    Examples:
      [bold]cernet sweep --preset A,B,C,D,E,F --rule bptt,release --seeds 10 --epochs 10000 --out runs/paper[/]
      [bold]cernet sweep --preset F --lr 3e-3,1e-2 --set truncate=10,20 --engine local --out runs/lr[/]
      [bold]cernet sweep --grid sweep.toml --address ray://head:10001 --out runs/cluster[/]
      [bold]cernet sweep --status runs/paper[/]   (where it stands; re-run the sweep to go on)
    """
    from cernet_cli.training.sweep import expand_grid, run_sweep

    if status is not None:
        with friendly_errors():
            _status(status, json_out)
        return
    with friendly_errors():
        check_output_dir(out)  # before the work: a folder (a device, FIFO or file is refused)
        flags = {"preset": preset, "rule": rule, "lr": lr, "seeds": seeds, "first_seed": first_seed, "epochs": epochs}
        grid, settings = build_grid(grid_file, flags, set_ or [])
        specs = expand_grid(grid)
        data = data or settings.get("data", "builtin")
        every = save_every or int(settings.get("save_every", 500))
        console.print(f"sweep: {len(specs)} run(s) on {escape(str(data))} ({engine.value}) -> {escape(str(out))}")
        with StepProgress("sweep", len(specs), console) as bar:
            res = run_sweep(
                specs,
                out,
                data,
                engine.value,
                workers,
                every,
                on_change=_progress(bar),
                address=address,
                gpus_per_task=gpus_per_task,
                overwrite=overwrite,
            )
        _report(res, json_out)


def _report(res, json_out) -> None:
    c = res.counts()
    for name, r in res.failed.items():
        console.print(f"[bold red]failed[/] {escape(name)}: {escape(str(r.get('error')))}", soft_wrap=True)
    resumed = {n: r["resumed_from"] for n, r in res.runs.items() if r.get("resumed_from") is not None}
    if resumed:
        console.print(
            "resumed from their last checkpoint: " + ", ".join(f"{escape(n)} at epoch {e:,}" for n, e in resumed.items())
        )
    console.print(
        f"sweep: {c['done']} trained, {c['skipped']} already finished, {c['failed']} failed "
        f"in {res.wall_s:.1f} s -> {escape(str(res.out))}/sweep.json"
    )
    write_json(json_out, {"out": str(res.out), "counts": c, "wall_s": res.wall_s, "runs": res.runs})
    if c["failed"]:
        raise typer.Exit(1)


def _hours(s: float | None) -> str:
    if s is None:
        return "?"
    return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.0f} min"


def _status(folder: Path, json_out) -> None:
    """`cernet sweep --status DIR`: one line a run, then the counts and the time left."""
    from cernet_cli.training.sweep import sweep_status

    st = sweep_status(folder)
    for r in st["runs"]:
        rate = f"{r['s_per_epoch']:.3f} s/epoch" if r["s_per_epoch"] else "no rate yet"
        state = r["state"] if r["state"] != "stopped" else "stopped (re-run the sweep to go on)"
        extra = f": {escape(str(r['error']))}" if r.get("error") else ""
        console.print(
            f"  {escape(r['run']):14s} {state:12s} epoch {r['epoch']:>6,} / {r['epochs']:,}  {rate:18s} left {_hours(r['left_s'])}{extra}",
            soft_wrap=True,
        )
    c = st["counts"]
    console.print(
        f"sweep {escape(str(folder))}: {c['finished']} finished, {c['in flight']} in flight, {c['stopped']} stopped, "
        f"{c['left']} not started, {c['failed']} failed; about {_hours(st['left_s'])} left at one run at a time "
        "(projected from the rates its runs measured)"
    )
    write_json(json_out, st)
