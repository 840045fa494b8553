"""`cernet record`: kinesthetic takes, a recorded example each (compliant arm, 20 Hz, 100 steps per letter)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

from cernet_cli import constants as K
from cernet_cli.cli.common import (
    BackendOpt,
    BackendOptsOpt,
    JsonOpt,
    RerunOpt,
    check_output_dir,
    console,
    friendly_errors,
    ranged,
    refuse_renamed,
    stopped_exit,
    write_json,
)


def record(
    letters: Annotated[
        str, typer.Option("--letters", "-l", help="Which letters to record, e.g. 'abc' (default: a-z).")
    ] = K.LETTERS,
    out: Annotated[
        Path,
        typer.Option(
            "--out", help="A .npz file, or a folder (then FOLDER/demonstrations.npz). Existing letters are kept and skipped."
        ),
    ] = Path("data/recorded"),
    backend: BackendOpt = "sim",
    backend_opt: BackendOptsOpt = None,
    steps: Annotated[
        int, typer.Option(help="Samples per letter at the control period (paper: 100 at 20 Hz).", **ranged("steps"))
    ] = K.STEPS_PER_LETTER,
    repeats: Annotated[
        int,
        typer.Option(
            help="Takes per letter; a file holding fewer gets the rest, so re-running with a larger number adds takes (new ones, from a simulated person too).",
            **ranged("count"),
        ),
    ] = 1,
    person_draws: Annotated[
        str,
        typer.Option(
            "--person-draws", help="Simulated person only (sim, a rehearsal server): what they draw, 'builtin' or a dataset path."
        ),
    ] = "builtin",
    old_reference: Annotated[Optional[str], typer.Option("--reference", hidden=True)] = None,
    countdown: Annotated[
        float, typer.Option(help="Seconds of countdown before each letter on a real robot (0: none).", **ranged("seconds", True))
    ] = 3.0,
    min_extent: Annotated[
        float,
        typer.Option(
            "--min-extent",
            help="Metres: a take whose tip spans less than this on every axis (nobody moved the arm) is refused and asked for again.",
            **ranged("metres", True),
        ),
    ] = K.MIN_TAKE_EXTENT,
    fresh: Annotated[bool, typer.Option("--fresh", help="Overwrite the output instead of resuming it.")] = False,
    rerun: RerunOpt = "off",
    json_out: JsonOpt = None,
):
    """Record takes (a recorded example of a letter each): for each letter the arm goes home, turns compliant, and its tip is
    sampled while it is moved by hand; then it stiffens and goes home.  Each finished letter is
    saved at once, so Ctrl-C keeps every finished letter and re-running resumes.

    Example: [bold]cernet record --backend sim --letters abc --out data/sim_abc -o variation=human[/]

    With [bold]--backend sim[/] the person is simulated (see `cernet backends` for its variation levels).
    """
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.experiments.record import RecordOptions, check_resume, resolve_out
    from cernet_cli.experiments.record import record as record_api
    from cernet_cli.files import output_lock
    from cernet_cli.robot.loop import session
    from cernet_cli.robot.registry import make_backend, parse_options
    from cernet_cli.viz.logger import VizConfig, open_viz
    from cernet_cli.viz.loop import LoopViz, chain

    with friendly_errors():
        refuse_renamed({"--reference": ("--person-draws", old_reference)})
        be = make_backend(backend, parse_options(backend_opt))
        path = resolve_out(out)
        check_output_dir(path.parent)
        if not fresh and path.is_file():  # another robot's or rate's file: refused before the arm moves
            check_resume(load_dataset(path), path, be)
        simulated = be.features.simulated
        vz = open_viz(rerun, config=VizConfig(title=f"cernet record --backend {backend}", console=console))
        hook = LoopViz(vz, be) if vz.enabled else None
        lock = output_lock(path.with_name(f".{path.name}.lock"), str(path))  # one recorder per file
        res = None
        try:
            with (
                lock,
                vz,
                session(be),
                Progress(
                    TextColumn("[bold]record {task.fields[letter]}"),
                    BarColumn(),
                    MofNCompleteColumn(),
                    console=console,
                    transient=True,
                ) as bar,
            ):
                if fresh and path.exists():  # under the lock: never another run's file
                    path.unlink()
                task = bar.add_task("record", total=steps, letter="")

                def on_letter(letter, k):
                    bar.reset(task, total=steps, letter=f"{letter} ({k + 1}/{repeats})")

                def saved(letter, k, n):  # a line per finished take: the file grows as the session goes
                    bar.print(escape(f"take {k + 1}/{repeats} of {letter!r} saved ({_takes(n)} in {path})"))

                demonstrator = be.features.can_demonstrate  # known once connected (a rehearsal server's person)
                _say_seed(be)
                options = RecordOptions(
                    repeats=repeats,
                    countdown=_countdown(0 if simulated else countdown),
                    min_extent=min_extent,
                    on_refused=lambda letter, why: bar.print(f"[yellow]refused[/]: {why}"),
                    on_saved=saved,
                    on_letter=chain(on_letter, hook and hook.on_letter),
                    on_step=chain(lambda t, x: bar.update(task, completed=t + 1), hook and hook.on_record_step),
                )
                person = person_draws if demonstrator else None
                res = record_api(be, letters, steps=steps, out=path, person_draws=person, options=options)
        except KeyboardInterrupt as e:
            if res is None:
                raise
            from cernet_cli.signals import hold

            hold(e)  # a stop while the arm or the viewer closed after the last take: the summary is still written
        _report(res, be, backend, json_out)


def _report(res, be, backend: str, json_out) -> None:
    """What was recorded, the --json summary; a stop (during the session or held after it): exit 130 / 143 / 129."""
    from cernet_cli.signals import deferred, pending

    with deferred(raise_after=False):  # the session is over: a stop now still leaves the summary
        s = res.summary()
        s.update(backend=backend, options=be.opts)
        if res.skipped:
            console.print(escape(f"already recorded, skipped: {''.join(res.skipped)}"))
        console.print(escape(f"recorded {''.join(res.recorded) or 'nothing'}; {_takes(s['trajectories'])} in {res.path}"))
        write_json(json_out, s)
        if res.interrupted or pending() is not None:
            console.print("[yellow]interrupted[/]: the finished letters are saved; run again to resume")
            raise stopped_exit()


def _countdown(seconds: float):
    """What a real robot's person hears before each take (nothing on a simulator: ``seconds`` 0)."""

    def cd(letter, k):
        if seconds <= 0:
            return
        for s in range(int(round(seconds)), 0, -1):
            console.print(f"letter [bold]{escape(letter)}[/]: take the arm to the start; recording in {s} s")
            time.sleep(1.0)
        console.print(f"[bold green]draw {escape(letter)}![/]")

    return cd


def _say_seed(be) -> None:
    """A simulated person's seed (drawn fresh unless given) and how to record the same takes again."""
    if be.features.can_demonstrate and be.opts.get("seed") is not None:
        seed = be.opts["seed"]
        console.print(f"simulated person: seed {seed} (-o seed={seed} repeats these takes)")


def _takes(n: int) -> str:
    return f"{n} trajectory" if n == 1 else f"{n} trajectories"
