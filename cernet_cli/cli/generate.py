"""`cernet generate`: reproduce learned letters in closed loop on a robot or the simulator."""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer
from rich.markup import escape
from rich.table import Table

from cernet_cli.cli.common import (
    BackendOpt,
    BackendOptsOpt,
    DeviceOpt,
    JsonOpt,
    ModelOpt,
    RerunOpt,
    SeedSelOpt,
    console,
    friendly_errors,
    letters_or_all,
    output_folder,
    ranged,
    refuse_renamed,
    resolve_device,
    write_json,
)
from cernet_cli.cli.common import out as stdout
from cernet_cli.progress import StepProgress

if TYPE_CHECKING:  # numpy is imported when a command runs, not when the CLI starts
    import numpy as np

LettersOpt = Annotated[
    Optional[str], typer.Option("--letters", "-l", help="Letters to generate, e.g. 'abc' (default: every class of the model).")
]
TruthOpt = Annotated[
    str,
    typer.Option(
        "--truth",
        help="Training trajectories to score DTW against: 'auto' (the model's training data if still on disk, else builtin), 'builtin' or a dataset path.",
    ),
]
RealtimeOpt = Annotated[
    bool, typer.Option("--realtime", help="Pace a simulator at the control period (robots always run in real time).")
]
# no typer range: the safety limits refuse a step past the backend's hard maximum (NaN, inf too) in one line
MaxStepOpt = Annotated[Optional[float], typer.Option(help="Largest tip move per tick (m); default: the backend's.")]


def generate(
    model: ModelOpt,
    backend: BackendOpt = "sim",
    backend_opt: BackendOptsOpt = None,
    letters: LettersOpt = None,
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Folder for generated.npz (dataset format) and steps.npz (per-step predictions, observations, commands, layer errors).",
        ),
    ] = Path("runs/generate"),
    open_loop: Annotated[
        bool, typer.Option("--open-loop", help="Play the model back without feedback (h_q = h_p), for comparison.")
    ] = False,
    truth: TruthOpt = "auto",
    old_reference: Annotated[Optional[str], typer.Option("--reference", hidden=True)] = None,
    takes: Annotated[
        bool,
        typer.Option(
            "--takes",
            help="Reproduce each training take from the class vector learnt for it (models trained on several "
            "takes a class keep one per take): every take of --letters, in training order, each scored "
            "against itself (a#1, a#2, ...) and drawn over it (generated.png: a panel per take; the Rerun view: each "
            "run's own take as its ground truth). Default: each class from its first take's learnt vector where "
            "the model has them (else its one-hot), scored against its first take.",
        ),
    ] = False,
    one_hot: Annotated[
        bool,
        typer.Option(
            "--one-hot",
            help="Each class from its one-hot, as the paper, also where the model learnt a vector per take "
            "(there the one-hot is the centre of its takes' vectors, never trained itself: a blend of the takes).",
        ),
    ] = False,
    steps: Annotated[
        Optional[int], typer.Option(help="Steps per letter (default: the training length).", **ranged("steps"))
    ] = None,
    realtime: RealtimeOpt = False,
    max_step: MaxStepOpt = None,
    seed: SeedSelOpt = None,
    device: DeviceOpt = "cpu",
    rerun: RerunOpt = "off",
    json_out: JsonOpt = None,
):
    """Closed-loop generation: the class vector is the letter's one-hot, or where the model learnt a
    vector per take (trained on several takes a class) its first take's (--takes: every training
    take's own; --one-hot: the one-hot anyway); each step the model predicts, the robot moves there
    (bounded), and the measured position is fed back.

    Examples:
      [bold]cernet generate --model runs/F --backend sim --letters abc --out runs/gen --json gen.json[/]
      [bold]cernet generate --model runs/mine --takes --letters a --out runs/gen_a[/]   (each of your takes)

    DTW per letter is the paper's (dtaidistance per axis, metres, mean over axes).
    """
    from cernet_cli.cli.common import check_output_dir
    from cernet_cli.compute import apply_threads
    from cernet_cli.data.truth import truth_for
    from cernet_cli.experiments.generate import LiveOptions
    from cernet_cli.model.memory import load_model
    from cernet_cli.robot.registry import make_backend, parse_options
    from cernet_cli.robot.safety import SafetyLimits

    with friendly_errors(), ExitStack() as held:
        refuse_renamed({"--reference": ("--truth", old_reference)})
        check_output_dir(out)  # before the arm moves: a folder we can write
        held.enter_context(output_folder(out, "the generate output folder"))  # one command writes it at a time
        apply_threads(0)  # per-step loops: one thread (cernet_cli.compute)
        mem = load_model(model, seed=seed, device=resolve_device(device))
        labels = letters_or_all(mem, letters)
        ref = truth_for(mem, truth)
        vectors, own = None, None
        if takes and one_hot:
            raise ValueError("--takes runs each take from its own vector; --one-hot each class from its one-hot: give one")
        if takes:
            labels, vectors, own = training_takes(mem, labels)
        elif not one_hot:
            vectors = first_take_vectors(mem, labels)
        be = make_backend(backend, parse_options(backend_opt))
        limits = SafetyLimits.from_features(be.features, max_step=max_step)
        T = steps or mem.steps
        # what steps.npz + generated.npz will need (float64 per step: 4 xyz arrays + layer errors), x2 for the temp file
        check_output_dir(out, need_bytes=2 * len(labels) * T * (12 + len(mem.config.nodes)) * 8)
        keeper = _Keeper(be, model, open_loop, out)
        live = LiveOptions(limits=limits, realtime=realtime, on_letter=keeper)
        res, error = _run(mem, be, labels, T, open_loop, live, ref, rerun, model, class_vectors=vectors, takes=own)
        from cernet_cli.signals import deferred

        # the run is over: a stop from here on is held (the exit code), the files, the summary and
        # the figure are still written
        with deferred(raise_after=False):
            table = res.score(ref, own)
            (gen_path, steps_path), failed = _save(res, be, model, open_loop, out)
            summary = _summary(mem, be, res, model, open_loop, takes, vectors, T, table, limits, ref, truth, gen_path, steps_path)
            stdout.print(dtw_table(table, open_loop))
            summary["clipping_explained"] = _explain(res, limits, ref, open_loop, out, failed, own)
            summary["error"] = str(error) if error else None
            _finish(res, error, failed, summary, json_out, gen_path, steps_path, keeper)


def _summary(mem, be, res, model, open_loop, takes, vectors, T, table, limits, ref, truth, gen_path, steps_path) -> dict:
    """The --json summary of a generation."""
    return {
        "model": str(model),
        "checkpoint": mem.meta.get("path"),
        "preset": mem.config.preset,
        "backend": be.name,
        "options": be.opts,
        "closed_loop": not open_loop,
        "letters": res.labels,
        "takes": takes,
        "class_vectors": "per take" if takes else "first take" if vectors is not None else "one-hot",
        "steps": T,
        "dtw": table,
        "clipping": res.clipping,
        "limits": limits.to_dict(),
        "truth": str((ref.metadata or {}).get("source", truth)),
        "interrupted": res.interrupted,
        "generated": str(gen_path) if gen_path else None,
        "steps_file": str(steps_path) if steps_path else None,
        "finished": [res.labels[i] for i in res.finished],
        "steps_done": res.steps_done,
    }


def dtw_table(table: dict, open_loop: bool) -> Table:
    """The DTW of every letter; the unit in the column header, so the short title never wraps."""
    t = Table(title=f"DTW per letter, {'open' if open_loop else 'closed'} loop")
    for c in ("letter", "DTW (x1e-1 m)"):
        t.add_column(c, no_wrap=True)
    for l, v in table["per_letter"].items():
        t.add_row(escape(l), f"{v * 10:.3f}")
    if table["mean"] is not None:
        t.add_row("[bold]mean ± sd", f"[bold]{table['mean'] * 10:.3f} ± {table['sd'] * 10:.3f}")
    return t


def _finish(res, error, failed, summary, json_out, gen_path, steps_path, keeper):
    """Say what was kept and why the run stopped; exit 2 (error), 130/143/129 (a stop) or 0."""
    from cernet_cli.cli.common import stopped_exit
    from cernet_cli.robot.backend import BackendError

    written = [str(p) for p in (gen_path, steps_path) if p]
    console.print(escape(f"wrote {' and '.join(written) or 'nothing'}"), soft_wrap=True)
    try:
        write_json(json_out, summary)
    except OSError as e:
        failed.append(f"{json_out} ({e.strerror or e})")
    partial = len(res.labels) - len(res.finished)
    kept = (
        ", ".join(
            ([f"{len(res.finished)} finished letter(s) saved in {gen_path}"] if gen_path else keeper.letters())
            + (
                [f"every step saved in {steps_path}" + (" (the partial letter marked by steps_done)" if partial else "")]
                if steps_path
                else []
            )
        )
        or "nothing"
    )
    if failed:
        raise OSError(f"could not write {', '.join(failed)}; kept: {kept}")
    if error:
        raise BackendError(f"{error} ({kept})")
    from cernet_cli.signals import pending, received

    if res.interrupted or pending() is not None:  # a stop during the run, or held after it
        import signal

        sig = received()
        why = "interrupted" if sig in (None, signal.SIGINT) else f"stopped by {signal.Signals(sig).name}"
        console.print(f"[yellow]{escape(str(why))}[/]: {escape(str(kept))}", soft_wrap=True)
        raise stopped_exit()


def _learnt_takes(mem) -> tuple[list[str], "np.ndarray | None"]:
    """The labels of the takes the checkpoint keeps a class vector for, in training order, and
    those vectors (N, K); ([], None) for a model trained without them."""
    names = [str(l) for l in (mem.meta.get("take_code_labels") or [])]
    return names, (mem.take_codes(names) if names else None)


def first_take_vectors(mem, labels: list[str]) -> "np.ndarray | None":
    """Each letter's class vector where the model learnt one per take: its class's first take's
    (the take generate scores it against), (B, K); None for a model without them (the one-hot).
    The one-hot is the centre of a class's take vectors and never trained itself: a smaller
    network draws it as a blend of the takes (docs/evaluation.md "A smaller network, more epochs")."""
    names, codes = _learnt_takes(mem)
    if codes is None:
        return None
    first: dict[str, int] = {}
    for i, l in enumerate(names):
        first.setdefault(l, i)
    if any(l not in first for l in labels):
        return None
    return codes[[first[l] for l in labels]]


def training_takes(mem, labels: list[str]) -> tuple[list[str], "np.ndarray", "np.ndarray"]:
    """``--takes``: the training takes of the classes ``labels``, in training order: their labels,
    the class vectors learnt for them (the checkpoint's take codes) and the takes themselves (the
    model's training data, found and checked by its stored path and hash)."""
    import numpy as np

    from cernet_cli.data.provenance import training_data

    names, codes = _learnt_takes(mem)
    if codes is None:
        raise ValueError(
            "--takes: this model keeps no class vector per take (it was trained on one take a class, "
            "or with --no-take-codes); generate its classes without --takes"
        )
    ds = training_data(mem)
    if [str(l) for l in ds.labels] != names:
        raise ValueError(f"--takes: the training data found ({ds.metadata.get('source')}) is not the takes the model learnt")
    wanted = set(labels)
    keep = [i for i, l in enumerate(names) if l in wanted]
    return [names[i] for i in keep], codes[keep], np.asarray(ds.trajectories[keep], dtype=np.float64)


def _run(mem, be, labels, T, open_loop, live, ref, rerun, model, class_vectors=None, takes=None):
    """The live part: every letter through the backend, ``live`` (the command's ``LiveOptions``)
    with the progress and the Rerun view's hooks added (each run's own training take as its
    ground truth with ``takes``, else the class's first take)."""
    from dataclasses import replace

    from cernet_cli.experiments.generate import GenerationAborted
    from cernet_cli.experiments.generate import generate as generate_api
    from cernet_cli.robot.loop import session
    from cernet_cli.viz.logger import VizConfig, open_viz
    from cernet_cli.viz.loop import LoopViz, chain

    vz = open_viz(rerun, config=VizConfig(classes=mem.classes, title=f"cernet generate --model {model}", console=console))
    mode = "open loop" if open_loop else "closed loop"
    hook = LoopViz(vz, be, truth=ref, mode=mode, takes=takes) if vz.enabled else None
    result = None
    try:
        with vz, session(be), StepProgress("generate", len(labels) * T, console, transient=True) as bar:
            try:
                result = (
                    generate_api(
                        mem,
                        be,
                        labels,
                        steps=T,
                        closed_loop=not open_loop,
                        options=replace(
                            live,
                            on_step=chain(lambda l, t, r: bar.update(advance=1, info=f"letter {l}"), hook and hook.on_step),
                            **(hook.future if hook else {}),
                        ),
                        class_vectors=class_vectors,
                    ),
                    None,
                )
            except GenerationAborted as e:  # the robot failed: save what was measured, then say so
                result = (e.partial, e)
    except KeyboardInterrupt as e:
        if result is None:
            raise
        from cernet_cli.signals import hold

        hold(e)  # a stop while the viewer or the arm closed after the run: its files are still written
    return result


class _Keeper:
    """``on_letter``: write the letters finished so far as each one finishes (atomically), so a
    SIGKILL loses at most the letter in progress.  A write that fails (a full disk) stops the run
    before the arm moves on: one line, the files written before kept as they were."""

    def __init__(self, be, model, open_loop, out):
        self.args, self.out = (be, model, open_loop, out), out
        self.on_disk: list[str] = []  # the letters generated.npz holds
        self.steps = None  # steps.npz, once written

    def __call__(self, done) -> None:
        (gen, steps), failed = _save(done, *self.args, live=True)
        if gen:
            self.on_disk = list(done.labels)
        self.steps = steps or self.steps
        if failed:
            raise OSError(
                f"could not write {', '.join(failed)} after letter {done.labels[-1]!r}, so the run "
                f"stopped there; kept: {self.kept()}"
            )

    def letters(self) -> list[str]:
        return (
            [f"{len(self.on_disk)} finished letter(s) ({''.join(self.on_disk)}) in {self.out / 'generated.npz'}"]
            if self.on_disk
            else []
        )

    def kept(self) -> str:
        return ", ".join(self.letters() + ([f"every step saved in {self.steps}"] if self.steps else [])) or "nothing"


def _save(res, be, model, open_loop, out, live: bool = False):
    """generated.npz (finished letters, dataset format) and steps.npz (every step, a partial
    letter marked); a failed write keeps the other one: -> (paths, what failed).  ``live``
    (between letters): a stop that comes during the write is raised after it."""
    from cernet_cli.data.dataset import save_dataset
    from cernet_cli.signals import deferred

    paths, failed = [None, None], []
    with deferred(raise_after=live):  # a second Ctrl-C / SIGTERM must not cut the save short
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            return (None, None), [f"{out} ({e.strerror or e})"]
        if res.finished:
            try:
                paths[0] = save_dataset(
                    res.dataset(
                        be.features.control_period,
                        {"robot": be.name, "source": f"cernet generate --model {model}", "closed_loop": not open_loop},
                    ),
                    out / "generated.npz",
                )
            except OSError as e:
                failed.append(f"{out / 'generated.npz'} ({e.strerror or e})")
        try:
            paths[1] = res.save_steps(out / "steps.npz")
        except OSError as e:
            failed.append(f"{out / 'steps.npz'} ({e.strerror or e})")
    return tuple(paths), failed


def _explain(res, limits, ref, open_loop, out, failed: list, takes=None):
    """Say why targets were clipped and whether it matters; draw the letters over their ground truth
    (with ``takes``, the training takes in run order: a panel per take, a#1, a#2, ..., each
    regeneration over its own take; a figure that cannot be written goes into ``failed``: the
    summary is still written)."""
    from rich.markup import escape

    from cernet_cli.report.clipping import explain_clipping
    from cernet_cli.report.figures import plot_letters

    info = explain_clipping(res.predictions, res.commands, res.clipping, limits)
    if info["clipped_total"]:
        console.print(escape(" ".join(info["lines"])), style="yellow" if info["matters"] else None)
    if res.finished:
        from cernet_cli.data.dataset import Dataset

        mode = "open" if open_loop else "closed"
        if takes is not None:  # each run against its own take: one panel per take
            from cernet_cli.experiments.generate import take_names

            names = take_names(res.labels)
            done = Dataset(res.observed[res.finished], [names[i] for i in res.finished], 1.0, {})
            under = Dataset(takes[res.finished], done.labels, 1.0, {})
            what = ("training take", f"{mode}-loop generation of each training take from its own class vector")
        else:
            done = Dataset(res.observed[res.finished], [res.labels[i] for i in res.finished], 1.0, {})
            under = ref
            what = ("training letter", f"{mode}-loop generation over the training letters")
        known = [l for l in dict.fromkeys(done.labels) if l in under.classes]
        try:
            fig = (
                plot_letters(
                    under.select(known),
                    out / "generated.png",
                    overlay=done,
                    title=what[1],
                    labels=(what[0], f"generated ({mode} loop)"),
                )
                if known
                else plot_letters(done, out / "generated.png", title=f"{mode}-loop generation")
            )
        except OSError as e:
            failed.append(f"{out / 'generated.png'} ({e.strerror or e})")
            return info
        info["figure"] = str(fig)
        console.print(f"[dim]figure {escape(str(fig))}[/]")
    return info
