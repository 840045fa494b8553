"""`cernet perturb`: generation with a disturbance (steps 40-45), and how each model recovers."""

from __future__ import annotations

import enum
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape
from rich.table import Table

from cernet_cli import constants as K
from cernet_cli.cli.common import (
    BackendOpt,
    BackendOptsOpt,
    DeviceOpt,
    JsonOpt,
    ModelOpt,
    RerunOpt,
    SeedSelOpt,
    check_output_dir,
    console,
    friendly_errors,
    letters_or_all,
    output_folder,
    ranged,
    refuse_renamed,
    resolve_device,
    stopped_exit,
    write_json,
)
from cernet_cli.cli.common import out as stdout
from cernet_cli.cli.generate import LettersOpt, MaxStepOpt, RealtimeOpt, TruthOpt


class Kind(str, enum.Enum):
    push = "push"
    offset = "offset"
    both = "both"


# two-line headers: at 80 columns they wrap instead of being cut ("unperturb…")
HEADERS = ("mode", "peak dev\n(cm)", "recovery\n(steps)", "not\nrecovered", "DTW after\nx1e-1", "same,\nunperturbed")


def _check_window(start: int, end: int, steps: int) -> None:
    if end >= steps - 1:
        raise ValueError(
            f"--start {start} --end {end}: the disturbance must end before the last step of the "
            f"model's {steps}-step letters (so that the recovery can be measured)"
        )


def perturb(
    model: ModelOpt,
    backend: BackendOpt = "sim",
    backend_opt: BackendOptsOpt = None,
    letters: LettersOpt = None,
    kind: Annotated[
        Kind,
        typer.Option(
            help="push: move the arm (the simulator's external force); offset: add it to the observation the model sees (the paper); both: one after the other."
        ),
    ] = Kind.both,
    size: Annotated[float, typer.Option(help="Disturbance size (m).", **ranged("metres", True))] = 0.03,
    direction: Annotated[str, typer.Option(help="x, -x, y, -y, z, -z or 'dx,dy,dz' (torso frame).")] = "x",
    start: Annotated[int, typer.Option(help="First disturbed step.", **ranged("step"))] = K.PERTURB_START,
    end: Annotated[int, typer.Option(help="Last disturbed step (inclusive).", **ranged("step"))] = K.PERTURB_END,
    tolerance: Annotated[
        float, typer.Option(help="Back within this distance (m) of the unperturbed run = recovered.", **ranged("metres", True))
    ] = 0.005,
    compare_model: Annotated[
        Optional[Path], typer.Option("--compare-model", help="A second run folder (e.g. a single-layer preset) run side by side.")
    ] = None,
    open_loop: Annotated[
        bool, typer.Option("--open-loop/--no-open-loop", help="Also play the main model back open loop (no feedback).")
    ] = True,
    out: Annotated[
        Optional[Path], typer.Option("--out", help="Folder for the per-step runs (<kind>_<mode>_{clean,perturbed}.npz).")
    ] = None,
    truth: TruthOpt = "auto",
    old_reference: Annotated[Optional[str], typer.Option("--reference", hidden=True)] = None,
    realtime: RealtimeOpt = False,
    max_step: MaxStepOpt = None,
    seed: SeedSelOpt = None,
    device: DeviceOpt = "cpu",
    rerun: RerunOpt = "off",
    json_out: JsonOpt = None,
):
    """Perturbation (paper Sec. 4.3): a disturbance during steps 40-45 while generating, and the
    recovery: peak deviation from the unperturbed run, steps until back within --tolerance, DTW
    after the disturbance; the model in closed loop beside its open-loop playback (and
    --compare-model) in the same run.

    Example: [bold]cernet perturb --model runs/F --compare-model runs/C --letters abc --kind both --size 0.03 --json p.json[/]
    """
    from cernet_cli.compute import apply_threads
    from cernet_cli.data.truth import truth_for
    from cernet_cli.experiments.generate import LiveOptions
    from cernet_cli.metrics.recovery import Perturbation
    from cernet_cli.model.memory import load_model
    from cernet_cli.robot.registry import make_backend, parse_options
    from cernet_cli.robot.safety import SafetyLimits

    with friendly_errors(), ExitStack() as held:
        refuse_renamed({"--reference": ("--truth", old_reference)})
        check_output_dir(out)  # before the arm moves (None: no --out)
        held.enter_context(output_folder(out, "the perturb output folder"))  # one command writes it at a time
        apply_threads(0)  # per-step loops: one thread (cernet_cli.compute)
        dev = resolve_device(device)
        mem = load_model(model, seed=seed, device=dev)
        models = {"model": mem}
        if compare_model is not None:
            models["compare"] = load_model(compare_model, device=dev)
        labels = letters_or_all(mem, letters)
        _check_window(start, end, mem.steps)
        for m in models.values():
            m.class_ids(labels)
        ref = truth_for(mem, truth)
        kinds = ["push", "offset"] if kind == Kind.both else [kind.value]
        perts = {k: Perturbation(k, size, direction, start, end) for k in kinds}
        be = make_backend(backend, parse_options(backend_opt))
        if "push" in kinds and not be.features.can_push:
            raise ValueError(f"backend {backend!r} cannot be pushed; use --kind offset")
        limits = SafetyLimits.from_features(be.features, max_step=max_step)
        live = LiveOptions(limits=limits, realtime=realtime)
        results, interrupted = _run_kinds(models, be, labels, perts, ref, tolerance, open_loop, live, rerun, model)
        from cernet_cli.signals import deferred

        # the runs are over: a stop from here on is held (the exit code), the files, the tables,
        # the figures and the summary are still written (as generate's last phase)
        held.enter_context(deferred(raise_after=False))
        summary = {
            "model": str(model),
            "compare_model": str(compare_model) if compare_model else None,
            "presets": {n: m.config.preset for n, m in models.items()},
            "backend": be.name,
            "options": be.opts,
            "letters": labels,
            "tolerance": tolerance,
            "kinds": {},
            "interrupted": interrupted,
        }
        runs = _save_and_print(results, summary, out, f"{size * 100:.1f} cm, steps {start}-{end}")
        if out is not None:
            _figures(runs, perts, ref, labels, out)
        if out is not None:
            console.print(f"per-step runs in {escape(str(out))}")
        _finish(summary, interrupted, results, json_out)


def _save_and_print(results, summary, out, what):
    """Each kind's per-step runs to ``out`` (if given) and its recovery table on stdout; returns
    {kind: {mode: (clean, perturbed)}}, the runs themselves."""
    kept = {}
    for k, r in results.items():
        runs = r.pop("runs")
        summary["kinds"][k] = r
        kept[k] = runs
        if out is not None:
            for mode, (clean, pert) in runs.items():
                clean.save_steps(out / f"{k}_{mode}_clean.npz")
                pert.save_steps(out / f"{k}_{mode}_perturbed.npz")
        t = Table(title=f"perturbation: {k} {what}")
        for c in HEADERS:
            t.add_column(c, overflow="fold")
        for mode, v in r["modes"].items():
            s = v["summary"]
            name = f"{mode} ({summary['presets'].get(mode, summary['presets']['model'])})" if mode != "open_loop" else "open loop"
            t.add_row(
                name,
                f"{s['peak_deviation_mean'] * 100:.2f}",
                "-" if s["recovery_steps_mean"] is None else f"{s['recovery_steps_mean']:.1f}",
                str(s["not_recovered"]),
                f"{s['dtw_after_mean'] * 10:.3f}",
                f"{s['dtw_after_unperturbed_mean'] * 10:.3f}",
            )
        stdout.print(t)
    return kept


def _figures(runs_by_kind, perts, ref, labels, out) -> None:
    """One figure per disturbance kind, of the first letter, in ``out``: the main model's layer
    errors, its deviation from the clean run and the paths (the other modes' perturbed paths beside)."""
    from cernet_cli.data.truth import truth_array
    from cernet_cli.report.figures import perturbation_figure

    names = {"open_loop": "open loop", "compare": "compare model"}
    for k, runs in runs_by_kind.items():
        clean, pert = runs["model"]
        p = perts[k]
        R = truth_array(ref, labels[:1], clean.observed.shape[1])[0]
        what = "push" if k == "push" else "observation offset"
        path = perturbation_figure(
            clean,
            pert,
            R,
            p,
            Path(out) / f"{k}_perturbation.png",
            title=f"letter {labels[0]}, closed loop: {p.size * 100:.1f} cm {what}, steps {p.start}-{p.end} (shaded)",
            others={names.get(m, m): v for m, v in runs.items() if m != "model"},
        )
        console.print(f"figure: {escape(str(path))}")


def _finish(summary, interrupted, results, json_out):
    """The summary, then exit 2 (the robot failed: the finished kinds are kept) or 130/143/129."""
    from cernet_cli.robot.backend import BackendError

    summary["interrupted"] = bool(interrupted)
    summary["error"] = None if interrupted in (True, False) else str(interrupted)
    write_json(json_out, summary)
    if interrupted not in (True, False):
        raise BackendError(f"{interrupted} (the finished disturbance kinds, {', '.join(results) or 'none'}, are kept)")
    from cernet_cli.signals import pending

    if interrupted or pending() is not None:  # a stop during the runs, or held after them
        raise stopped_exit()


def _run_kinds(models, be, labels, perts, ref, tolerance, open_loop, live, rerun, model):
    """Each disturbance kind in turn on one connected backend, ``live`` (the command's
    ``LiveOptions``) with the progress lines and the Rerun view's hooks added; Ctrl-C keeps the
    kinds done."""
    from dataclasses import replace

    from cernet_cli.experiments.perturb import perturb as perturb_api
    from cernet_cli.robot.backend import BackendError
    from cernet_cli.robot.loop import session
    from cernet_cli.viz.logger import VizConfig, open_viz
    from cernet_cli.viz.loop import LoopViz, chain

    mem = models["model"]
    results = {}
    vz = open_viz(rerun, config=VizConfig(classes=mem.classes, title=f"cernet perturb --model {model}", console=console))
    hook = LoopViz(vz, be, truth=ref) if vz.enabled else None
    interrupted = False
    with vz, session(be):
        try:
            for k, p in perts.items():
                if hook is not None:
                    hook.perturbation = p
                console.print(
                    f"[bold]{k}[/] {p.size * 100:.1f} cm along {p.direction.round(3).tolist()}, steps {p.start}-{p.end}"
                )
                results[k] = perturb_api(
                    models,
                    be,
                    labels,
                    p,
                    truth=ref,
                    tolerance=tolerance,
                    open_loop=open_loop,
                    options=replace(
                        live,
                        on_run=chain(
                            lambda mode, pert: console.print(f"  {mode} {'perturbed' if pert else 'unperturbed'}"),
                            hook and (lambda mode, pert, k=k: hook.on_run(f"{k}, {mode}", pert)),
                        ),
                        on_step=hook and hook.on_step,
                        **(hook.future if hook else {}),
                    ),
                )
        except KeyboardInterrupt:  # the arm is made safe by session(); keep the kinds done
            interrupted = True
            console.print(f"[yellow]interrupted[/]: keeping the finished disturbance kinds ({', '.join(results) or 'none'})")
        except BackendError as e:  # the robot failed: keep the kinds done, then say so
            interrupted = e
    return results, interrupted
