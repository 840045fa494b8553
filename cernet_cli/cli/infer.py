"""`cernet infer`: online class inference (by synthesis, or the paper's past reconstruction), with its confidence signal."""

from __future__ import annotations

import enum
from contextlib import ExitStack
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape

from cernet_cli import constants as K
from cernet_cli.cli.common import (
    BackendOpt,
    BackendOptsOpt,
    JsonOpt,
    ModelOpt,
    RerunOpt,
    SeedSelOpt,
    console,
    friendly_errors,
    letters_or_all,
    ranged,
    refuse_renamed,
    write_json,
)
from cernet_cli.cli.common import out as stdout
from cernet_cli.inference.config import Hypotheses, Init, Kernel, Method, Optimizer, Param, Regen
from cernet_cli.progress import heartbeat


def _top_table(r, classes, k: int = 3):
    from rich.table import Table

    t = Table(title=f"step {r.t + 1}   reconstruction error {r.mse:.2e}   {r.step_ms:.0f} ms", expand=False)
    t.add_column("rank")
    t.add_column("class")
    t.add_column("C", justify="right")
    t.add_column("p", justify="right")
    for i in range(min(k, len(r.labels))):
        t.add_row(str(i + 1), escape(r.labels[i]), f"{r.C[r.top[i]]:+.3f}", f"{r.scores[i]:.2f}")
    return t


class Settings(str, enum.Enum):
    """``--settings``: a named set of recognition settings (``inference.config.named_config``)."""

    default = "default"
    paper = "paper"
    release = "release"


# InferConfig fields a named set of settings sets; an option given on the command line still wins
SETTINGS_FIELDS = (
    "alpha_c",
    "window",
    "iters",
    "optimizer",
    "param",
    "init",
    "regen",
    "every",
    "restarts",
    "kernel",
    "method",
    "hypotheses",
    "velocity_weight",
    "cost",
    "band",
    "end_window",
    "temperature",
)
SETTINGS_FIELDS += ("refine", "refine_top", "refine_prior")  # inference/refine.py


def infer(
    ctx: typer.Context,
    model: ModelOpt,
    backend: BackendOpt = "sim",
    backend_opt: BackendOptsOpt = None,
    from_file: Annotated[
        Optional[Path],
        typer.Option(
            "--from",
            help="Recognise the trajectories of a dataset file (.npz or raw .npy); labels, when they are classes of the model, are scored.",
        ),
    ] = None,
    letter_trials: Annotated[
        int,
        typer.Option(
            "--letter-trials",
            "-n",
            help="Simulated trials per letter (sim backend): each a fresh random C start and a fresh simulated take.",
            **ranged("count"),
        ),
    ] = 10,
    letters: Annotated[
        Optional[str], typer.Option("--letters", "-l", help="Letters to run, e.g. 'abc' (default: every class).")
    ] = None,
    variation: Annotated[
        str, typer.Option(help="Simulated demonstrator variation: none|low|human|high or a gain on 'human'.")
    ] = "human",
    person_draws: Annotated[
        str,
        typer.Option(
            "--person-draws",
            help="What the simulated person draws (and the DTW peer's templates when the model's training data is not found): 'auto' (the model's training data), 'builtin' or a dataset path.",
        ),
    ] = "auto",
    live: Annotated[
        bool, typer.Option("--live", help="One live trial through the control loop (default for every backend but sim).")
    ] = False,
    settings: Annotated[
        Settings,
        typer.Option(
            "--settings",
            help="default: the options below as given | paper: the paper's text (sgd on raw C, alpha_c 2.5e-2, W 50) | release: the authors' released rule (whole past, 15 iterations, local C step alpha_c 1000 multi / 40 single on raw C, C0 = 0.05 N(0,1); inference/release.py). Options given on the command line override these settings.",
        ),
    ] = Settings.default,
    old_reference: Annotated[Optional[str], typer.Option("--reference", hidden=True)] = None,
    old_recipe: Annotated[Optional[str], typer.Option("--recipe", hidden=True)] = None,
    method: Annotated[
        Method,
        typer.Option(
            help="synthesis: one regenerated hypothesis per class (or per training demo), re-timed, lowest elastic reconstruction error wins, calibrated p(class) | past: the paper's past reconstruction (gradient steps on C; --alpha-c ... --kernel)."
        ),
    ] = Method.synthesis,
    hypotheses: Annotated[
        Hypotheses,
        typer.Option(
            help="synthesis: onehot (one per class) | demos (one fitted C per training take) | both | auto (demos when the calibration has them)."
        ),
    ] = Hypotheses.auto,
    velocity_weight: Annotated[
        Optional[float],
        typer.Option(
            "--velocity-weight",
            help="synthesis: weight of the velocity error beside the position error (default: fitted with the "
            "temperature on the training takes, the one of 2, 3, 5, 8 of lowest NLL; uncalibrated 5).",
            **ranged("weight", True),
        ),
    ] = None,
    cost: Annotated[
        str,
        typer.Option(
            help="synthesis: dtw (DTW of the prefix against each hypothesis's same-length prefix) | grid (a grid of time scales x shifts, with --offset)."
        ),
    ] = "dtw",
    band: Annotated[
        int,
        typer.Option(
            help="synthesis, dtw: Sakoe-Chiba band in steps (0: none; 3 is best on PbDlib handwriting).", **ranged("band")
        ),
    ] = 0,
    end_window: Annotated[
        float,
        typer.Option(
            "--end-window",
            help="synthesis, dtw: after n observed steps the prefix may end anywhere within n +- this "
            "fraction of n of each hypothesis (0: at step n). For takes whose timing varies within a "
            "take, as the simulated person's (0.12 measured there); on PbDlib handwriting it makes the "
            "confidence at 25 % observed over-sure (docs/inference.md, 'Where the prefix ends').",
            **ranged("window_fraction", True),
        ),
    ] = 0.0,
    offset: Annotated[
        bool, typer.Option("--offset/--no-offset", help="synthesis, grid: also infer a translation of the letter (closed form).")
    ] = True,
    offset_prior: Annotated[
        float,
        typer.Option(
            "--offset-prior", help="synthesis: weight (in steps) of the translation's Gaussian prior.", **ranged("weight", True)
        ),
    ] = 30.0,
    temperature: Annotated[
        Optional[float],
        typer.Option(help="synthesis: softmax temperature (default: the calibrated one).", **ranged("rate", True)),
    ] = None,
    calibrate: Annotated[
        Optional[Path],
        typer.Option(
            "--calibrate",
            help="synthesis: fit the per-demo class vectors and the temperature on this dataset (default: the model's training data) and store them beside the checkpoint.",
        ),
    ] = None,
    refine: Annotated[
        int,
        typer.Option(
            "--refine",
            help="synthesis, dtw: gradient steps on C per control step that move the best classes' class vectors so the network's regeneration explains the prefix seen so far (DTW loss, tolerant of timing): reaches a person's take between the stored ones. 0: off (stored hypotheses only). Each gradient step costs about 5 ms of CPU with E; it did not raise Top-1 on the models measured (docs/inference.md).",
            min=0,
            max=100,
        ),
    ] = 0,
    refine_top: Annotated[
        int,
        typer.Option(
            "--refine-top",
            help="synthesis, --refine: how many of the best classes are refined at once (round robin).",
            **ranged("count"),
        ),
    ] = 3,
    refine_prior: Annotated[
        float,
        typer.Option(
            "--refine-prior",
            help="synthesis, --refine: weight of ||C - C_0||^2 per step (C_0 the stored take a refinement starts from); smaller lets wrong classes bend to fit (docs/inference.md).",
            **ranged("weight", True),
        ),
    ] = 0.1,
    commit_at: Annotated[
        Optional[float],
        typer.Option(
            "--commit-at",
            help="Early decision: name the class as soon as its probability reaches P (reports accuracy, earliness, their harmonic mean).",
            **ranged("probability", True),
        ),
    ] = None,
    alpha_c: Annotated[
        float, typer.Option("--alpha-c", help="Step size on C (the paper: 2.5e-2 with sgd).", **ranged("rate", True))
    ] = K.ALPHA_C,
    window: Annotated[int, typer.Option(help="Past-reconstruction window W (steps).", **ranged("iters"))] = K.WINDOW,
    iters: Annotated[int, typer.Option(help="Iterations per step (n_iter).", **ranged("iters"))] = K.N_ITER,
    optimizer: Annotated[
        Optimizer,
        typer.Option(
            help="adam | sgd (the paper's rule; with --param raw it is the paper exactly) | norm (normalised gradient)."
        ),
    ] = Optimizer.adam,
    param: Annotated[
        Param,
        typer.Option(
            help="softmax: optimise z with C = softmax(z) (C stays on the simplex of the trained one-hots) | raw: optimise C itself (paper)."
        ),
    ] = Param.softmax,
    init: Annotated[
        Init,
        typer.Option(
            help="noise: C0 ~ N(0, 0.1^2) (paper) | onehot: one restart per class, each one-hot + the noise (K times the work)."
        ),
    ] = Init.noise,
    regen: Annotated[
        Regen,
        typer.Option(
            help="Window regeneration: zero (open loop from a zero state at t=0, the authors' code) | open (open loop from the stored online state) | feedback (from the stored state with posterior feedback)."
        ),
    ] = Regen.zero,
    every: Annotated[int, typer.Option(help="Update C every k-th step (and at the last).", **ranged("iters"))] = 1,
    restarts: Annotated[
        int, typer.Option(help="Independent C starts per trial; the lowest-MSE one is reported.", **ranged("count"))
    ] = 1,
    kernel: Annotated[
        Kernel,
        typer.Option(
            help="auto: numba for a single live trial, torch for batches | torch (batched) | numba (single-trial kernel, fits a 20 Hz loop with F)."
        ),
    ] = Kernel.auto,
    dtw: Annotated[
        bool, typer.Option("--dtw/--no-dtw", help="Also score the nearest-neighbour DTW peer on the same trials.")
    ] = True,
    seed: Annotated[int, typer.Option(help="Seed of the C starts and the simulated takes.")] = 0,
    model_seed: SeedSelOpt = None,
    out: Annotated[
        Optional[Path],
        typer.Option("--out", help="Folder for trials.npz (final C, Top-1/Top-2, MSE, C history) and the figures."),
    ] = None,
    rerun: RerunOpt = "off",
    json_out: JsonOpt = None,
    verbose: Annotated[
        bool,
        typer.Option(
            "--verbose",
            "-v",
            help="Also a line per trial (letter, predicted, confidence, the step it committed) and the paper's "
            "reconstruction-error statistics (Fig. 5).",
        ),
    ] = False,
):
    """Recognise which class is being performed, online, with a calibrated confidence p(class).

    Examples:
      [bold]cernet infer --model runs/F --backend sim --letter-trials 10 --out runs/infer --json infer.json[/]
      [bold]cernet infer --model runs/F --letter-trials 10 --commit-at 0.9[/]   (early decisions)
      [bold]cernet infer --model runs/F --letter-trials 10 --method past --optimizer sgd --param raw[/]   (the paper's rule exactly)
      [bold]cernet infer --model runs/F --from my_recordings.npz[/]
      [bold]cernet infer --model runs/F --from my_recordings.npz --refine 1[/]   (also refine C online by gradient on the prefix)
      [bold]cernet infer --model runs/F --backend reachy -o host=192.168.1.42[/]   (live: move the arm, watch the Top-3)
    """
    with friendly_errors(), ExitStack() as held:
        from cernet_cli.cli.common import check_output_dir, output_folder
        from cernet_cli.compute import apply_threads

        check_output_dir(out)  # before the work (None: no --out)
        held.enter_context(output_folder(out, "the infer output folder"))  # one command writes it at a time
        if old_recipe is not None and old_recipe.strip().lower() == "reference":
            old_recipe = "release"  # the release's settings' old name, named as now
        refuse_renamed({"--reference": ("--person-draws", old_reference), "--recipe": ("--settings", old_recipe)})
        with heartbeat(f"loading {model}", console=console):
            from cernet_cli.model.memory import load_model

            apply_threads(0)  # per-step loops: one thread (cernet_cli.compute)
            mem = load_model(model, seed=model_seed)
        cfg = _config(ctx, settings, mem.net.n_layers, seed)
        cal = _calibration(mem, cfg, calibrate)
        if from_file is None and (live or not _simulates_person(backend)):
            return _live(
                mem,
                backend,
                backend_opt,
                cfg,
                letters,
                person_draws,
                out,
                json_out,
                rerun=rerun,
                calibration=cal,
                commit_at=commit_at,
            )
        return _batch(
            mem,
            model,
            backend,
            backend_opt,
            from_file,
            letter_trials,
            letters,
            variation,
            person_draws,
            cfg,
            dtw,
            seed,
            out,
            json_out,
            rerun=rerun,
            calibration=cal,
            commit_at=commit_at,
            verbose=verbose,
        )


class _Defaults:
    """A typer context holding only this command's option defaults (nothing given on the command line)."""

    def __init__(self, command):
        import inspect

        self.params = {
            n: p.default for n, p in inspect.signature(command).parameters.items() if p.default is not inspect.Parameter.empty
        }

    def get_parameter_source(self, name):
        return None


def default_config(mem, seed: int = 0):
    """(InferConfig, calibration) of a bare `cernet infer --model M`: the command's own option
    defaults, so the Python examples recognise exactly as the CLI does and follow its changes."""
    cfg = _config(_Defaults(infer), Settings.default, mem.net.n_layers, seed)
    return cfg, _calibration(mem, cfg, None)


def calibrate_default(mem, training=None):
    """Fit and store beside the checkpoint the calibration a bare `cernet infer --model M` uses, with
    its progress on the console (what `cernet train` does at its end); returns its path, or None."""
    from cernet_cli.inference.calibration import calibration_path, find_calibration
    from cernet_cli.progress import Reporter

    cfg = _config(_Defaults(infer), Settings.default, mem.net.n_layers, 0)
    say = lambda m: console.print(f"[dim]{escape(m)}[/]", soft_wrap=True)  # noqa: E731
    cal, why = find_calibration(mem, cfg, training, log=say, reporter=Reporter(console))
    if cal is None:
        console.print(f"[yellow]recognition is not calibrated yet: {escape(why)}; cernet infer --calibrate DATA does it[/]")
        return None
    return calibration_path(mem)


def print_batch(rec, verbose: bool = False) -> None:
    """What `cernet infer` prints for a batch of trials (accuracy, confidence), for the examples."""
    _print_batch(rec, verbose)


def _calibration(mem, cfg, data):
    """synthesis: the stored calibration, else fitted now (on --calibrate DATA or the model's training
    data, found by path and content hash); None, with one yellow line saying why, when neither."""
    if cfg.method != "synthesis":
        return None
    from rich.markup import escape

    from cernet_cli.inference.calibration import find_calibration

    training = None
    if data is not None:
        from cernet_cli.data.dataset import load_dataset
        from cernet_cli.data.provenance import check_classes

        training = load_dataset(data)
        check_classes(mem, training, f"--calibrate {data}")
        from cernet_cli.inference.calibration import calibration_path

        p = calibration_path(mem)
        if p is not None and p.exists():
            p.unlink()  # refit on the data asked for
    from cernet_cli.progress import Reporter

    say = lambda m: console.print(f"[dim]{escape(m)}[/]", soft_wrap=True)  # noqa: E731
    cal, why = find_calibration(mem, cfg, training, log=say, reporter=Reporter(console))
    if cal is None:
        stored = (mem.meta.get("data") or {}).get("path")
        console.print(
            f"[yellow]recognition is uncalibrated (temperature 1, one hypothesis per class): {escape(why)}; "
            f"pass --calibrate DATA, the dataset it was trained on"
            + (f" (trained on {escape(str(stored))})" if stored else "")
            + "[/]",
            soft_wrap=True,
        )
    return cal


def _config(ctx: typer.Context, settings: Settings, n_layers: int, seed: int):
    """The InferConfig of the named ``settings``, with the options given on the command line on top."""
    from cernet_cli.inference.config import named_config

    def value(v):
        return v.value if isinstance(v, enum.Enum) else v

    p = ctx.params
    if settings == Settings.default:
        offset_prior = p["offset_prior"] if p["offset"] and p["cost"] == "grid" else None
        return named_config(
            "default", n_layers, seed=seed, offset_prior=offset_prior, **{n: value(p[n]) for n in SETTINGS_FIELDS}
        )
    given = {}
    for n in SETTINGS_FIELDS:
        src = ctx.get_parameter_source(n)
        if src is not None and src.name == "COMMANDLINE":
            given[n] = value(p[n])
    return named_config(settings.value, n_layers, seed=seed, **given)


def _batch(
    mem,
    model,
    backend,
    backend_opt,
    from_file,
    letter_trials,
    letters,
    variation,
    person_draws,
    cfg,
    dtw,
    seed,
    out,
    json_out,
    rerun="off",
    calibration=None,
    commit_at=None,
    verbose=False,
):
    from cernet_cli.data.dataset import DatasetError, load_dataset
    from cernet_cli.experiments.recognise import Scoring, recognise, recorded_trials, simulated_trials
    from cernet_cli.experiments.recognise import person_draws as drawn
    from cernet_cli.robot.registry import make_backend, parse_options

    if from_file is not None and person_draws == "auto":  # recorded trials need no simulated person (replay, DTW only)
        try:
            ref = drawn(mem, person_draws)
        except DatasetError:
            ref = None
    else:
        ref = drawn(mem, person_draws)
    copies = None
    if from_file is not None:
        trials = recorded_trials(load_dataset(from_file), str(from_file))
        copies = _copies(mem, trials.observed)
    else:
        robot = make_backend(backend, parse_options(backend_opt))
        if not robot.features.can_demonstrate:
            raise DatasetError(
                f"--letter-trials needs a backend with a built-in demonstrator (sim), not {backend!r}; "
                "use --live for a robot or --from a recording"
            )
        labels = [l for l in letters_or_all(mem, letters) for _ in range(letter_trials)]
        console.print(f"simulating {len(labels)} takes (variation {variation}, seed {seed}) ...")
        with heartbeat("simulating takes", console=console):
            trials = simulated_trials(mem, ref, labels, robot, variation, seed=seed)
    observed, labels = trials.observed, trials.labels
    if cfg.method == "synthesis":
        how = (
            f"DTW (band {cfg.band or 'none'}" + (f", end within +-{cfg.end_window:g} n" if cfg.end_window else "") + ")"
            if cfg.cost == "dtw"
            else f"{len(cfg.time_scales)}x{len(cfg.time_shifts)} re-timings"
            + (f", offset prior {cfg.offset_prior:g}" if cfg.offset_prior is not None else "")
        )
        console.print(
            f"recognising {len(observed)} trials of {observed.shape[1]} steps by synthesis: hypotheses "
            f"{cfg.hypotheses}, {how}, velocity weight {_weight_text(cfg, calibration)}"
        )
    else:
        console.print(
            f"recognising {len(observed)} trials of {observed.shape[1]} steps by past reconstruction: "
            f"{cfg.optimizer} alpha_c {cfg.alpha_c:g}, "
            f"W {cfg.window if cfg.window < observed.shape[1] else 'whole past'}, {cfg.iters} iters every "
            f"{cfg.every} step(s), regen {cfg.regen}, restarts {cfg.restarts}, C step {cfg.c_step} on {cfg.param} C"
        )
    from cernet_cli.progress import Reporter

    rec = recognise(
        mem,
        trials,
        cfg,
        Scoring(truth=ref, dtw=dtw, commit_at=commit_at),
        calibration=calibration,
        reporter=Reporter(console),
    )
    _replay(rerun, mem, rec, ref)
    if rec.stats is None:
        console.print("[yellow]labels are not classes of this model: predictions only, no accuracy[/]")
    if out is not None:
        with heartbeat(f"writing {out} (trials and figures)", console=console, start=True):
            wrote = rec.save(out)
        console.print(f"[dim]wrote {escape(str(wrote))}[/]")
    summary = {"model": str(model), "config": cfg.to_dict(), **rec.summary()}
    if from_file is not None:
        summary["training_copies"] = copies
    from cernet_cli.data.provenance import trained_on_paper_letters

    paper = trained_on_paper_letters(mem) and set(labels) == set(mem.classes)
    _print_batch(rec, verbose, paper, commit_at)
    write_json(json_out, summary)
    return summary


def _copies(mem, observed) -> dict | None:
    """How many queries are (near-)copies of the model's training takes; one yellow line when some are."""
    from cernet_cli.data.provenance import training_copies

    with heartbeat("comparing the queries with the training takes", console=console, start=True):
        found = training_copies(mem, observed)
    if found is None:
        return None
    line = found.line("queries")
    if line:
        console.print(f"[yellow]{escape(line)}[/]", soft_wrap=True)
    return {"n": found.n, "of": len(found.of), "tolerance_m": found.tolerance_m, "take": found.of}


def _weight_text(cfg, calibration) -> str:
    """'3 (fitted)' or the weight asked for."""
    from cernet_cli.inference.config import scoring_config

    w = scoring_config(cfg, calibration).velocity_weight
    return f"{w:g}" + (" (fitted)" if cfg.velocity_weight is None and calibration is not None else "")


def _replay(rerun, mem, rec, ref):
    """Batched trials, replayed into Rerun one after the other."""
    from cernet_cli.viz.logger import VizConfig, open_viz

    vz = open_viz(rerun, config=VizConfig(classes=mem.classes, title=f"cernet infer ({rec.trials.source})", console=console))
    with vz:
        for b, label in enumerate(rec.trials.labels if vz.enabled else []):
            r = ref.trajectories[ref.classes.index(label)] if ref is not None and label in ref.classes else None
            vz.replay(
                label,
                rec.trials.observed[b],
                rec.result.C_history[b],
                rec.result.mse_history[b],
                mode=f"trial {b + 1}",
                truth=r,
            )


def _print_batch(rec, verbose: bool = False, paper: bool = False, commit_at: float | None = None) -> None:
    """One table of accuracy and confidence by the fraction observed, each missing number said once;
    ``verbose``: a line per trial first, and the paper's reconstruction-error statistics."""
    stats = rec.stats
    if verbose or stats is None:
        stdout.print(_trials_table(rec, commit_at))
    if stats is None:
        return
    stdout.print(f"{len(rec.trials.labels)} trials, recognised in {rec.result.wall_s:.1f} s")
    stdout.print(_accuracy_table(rec))
    for note in _table_notes(rec):
        stdout.print(note, style="dim", soft_wrap=True)
    if paper:
        stdout.print(
            f"the paper (Sec. 4.4: model F on these 26 letters, 260 trials): Top-1 {K.PAPER_TOP1:.2f}, Top-2 {K.PAPER_TOP2:.2f} at 100 %",
            soft_wrap=True,
        )
    if stats.get("early"):
        e = stats["early"]
        stdout.print(
            f"commit at p >= {e['threshold']:g}: accuracy {e['accuracy']:.3f}, earliness {e['earliness']:.2f}, "
            f"harmonic mean {e['harmonic_mean']:.3f}"
        )
    if verbose or rec.result.config.method == "past":  # past reconstruction: the error is its confidence
        _print_confidence(stats["confidence"])


def _accuracy_table(rec):
    """fraction observed | Top-1 | Top-2 | (DTW-1NN) | ECE (floor) | AUROC."""
    from rich.table import Table

    stats = rec.stats
    cal = stats.get("calibration") or []
    peer = {r["fraction"]: r["top1"] for r in rec.dtw_nn or []}
    t = Table(title=None, expand=False, pad_edge=False)
    t.add_column("observed", justify="right")
    for c in ("Top-1", "Top-2") + (("DTW-1NN Top-1",) if peer else ()) + (("ECE (floor)", "AUROC") if cal else ()):
        t.add_column(c, justify="right")
    for i, r in enumerate(stats["accuracy_vs_fraction"]):
        row = [f"{r['fraction']:.0%}", f"{r['top1']:.2f}", f"{r['top2']:.2f}"]
        if peer:
            row.append(f"{peer[r['fraction']]:.2f}" if r["fraction"] in peer else "–")
        if cal:
            c = cal[i]
            star = "*" if c["ece_p"] < 0.05 else ""
            row += [f"{c['ece']:.3f} ({c['ece_floor']:.3f}){star}", "–" if c["auroc"] is None else f"{c['auroc']:.2f}"]
        t.add_row(*row)
    return t


def _table_notes(rec) -> list[str]:
    """What the table's columns mean, and why a number is missing (each once)."""
    cal = rec.stats.get("calibration") or []
    notes = []
    if rec.dtw_nn:
        notes.append("DTW-1NN: the nearest training take by DTW of the same prefix (the peer to beat)")
    if cal:
        notes.append(
            f"ECE: the gap between confidence (p of the top class) and accuracy; in brackets what perfectly "
            f"calibrated confidences would score on these {len(rec.trials.labels)} trials (an ECE under it is noise)"
            + ("; *: more than noise (p < 0.05)" if any(c["ece_p"] < 0.05 for c in cal) else "")
        )
        notes.append("AUROC: how well p of the top class ranks the right trials above the wrong ones (0.5 chance, 1 perfect)")
        missing = [f"{c['fraction']:.0%}" for c in cal if c["auroc"] is None]
        if missing:
            notes.append(
                f"AUROC –: at {', '.join(missing)} every trial was right (or every one wrong), so there is nothing to rank"
            )
    return notes


def _committed(rec, commit_at: float | None):
    """Per trial, the 0-based step it committed at and whether it did: with ``commit_at`` P the first
    step whose top p reached P; else the step from which its last prediction no longer changed."""
    import numpy as np

    p = rec.result.probabilities
    if commit_at is not None:
        from cernet_cli.metrics.calibration import commit_steps

        return commit_steps(p.max(-1), commit_at)
    top = p.argmax(-1)  # (B, T)
    changed = top != top[:, -1:]
    last = np.where(changed.any(axis=1), p.shape[1] - 1 - np.argmax(changed[:, ::-1], axis=1), -1)
    return last + 1, np.ones(len(top), dtype=bool)


def _trials_table(rec, commit_at: float | None):
    """A row per trial: its letter, the prediction, p of it, the second guess, the step it committed."""
    from rich.table import Table

    p = rec.result.probabilities
    T = p.shape[1]
    step, reached = _committed(rec, commit_at)
    how = f"the first step p reached {commit_at:g}" if commit_at is not None else "from then on the prediction held"
    t = Table(title=None, caption=f"committed: {how}", expand=False, pad_edge=False)
    for c in ("trial", "letter", "predicted", "p", "Top-2", "committed"):
        t.add_column(c, justify="right" if c in ("trial", "p") else "left")
    for b, (label, a, second) in enumerate(zip(rec.trials.labels, rec.top1, rec.top2)):
        mark = "" if rec.stats is None else (" ✓" if a == label else " ✗")
        when = f"step {int(step[b]) + 1}/{T}" if reached[b] else f"never (p < {commit_at:g})"
        t.add_row(str(b + 1), escape(label), escape(a) + mark, f"{p[b, -1].max():.2f}", escape(second), when)
    return t


def _print_confidence(c):
    """The paper's confidence signal (Fig. 5): the reconstruction error of the three groups, their
    Mann-Whitney tests and the AUROC of the error (not of p, as the table's); one line instead when a
    group has fewer than MIN_GROUP_N trials."""
    from cernet_cli.metrics.recognition import GROUP_NAMES, MIN_GROUP_N, pair_label, small_sample_notes

    g = c["groups"]
    sizes = ", ".join(f"{GROUP_NAMES[k]} {v['n']}" for k, v in g.items())
    stdout.print(
        "reconstruction error (the paper's confidence signal, Fig. 5), median: "
        + ", ".join(f"{GROUP_NAMES[k]} {v['median']:.2e} (n={v['n']})" for k, v in g.items() if v["n"]),
        soft_wrap=True,
    )
    tests = [(k, v) for k, v in c["mann_whitney_u"].items() if v.get("enough", min(v["n"]) >= MIN_GROUP_N) and v["U"] is not None]
    for k, v in tests:
        stdout.print(f"  Mann-Whitney U, {pair_label(k)} (n={v['n'][0]}, {v['n'][1]}): U={v['U']:.0f} p={v['p']:.2g}")
    n = c.get("auroc_n", [0, 0])
    if c["auroc_top1_correct"] is not None and c.get("auroc_enough", min(n) >= MIN_GROUP_N):
        stdout.print(
            f"  AUROC of the error, Top-1 correct vs not (n={n[0]}, {n[1]}): {c['auroc_top1_correct']:.3f} "
            "(the table's AUROC ranks by p of the top class)"
        )
    if small_sample_notes(c):
        stdout.print(
            f"  its tests need {MIN_GROUP_N} trials in each group (here {sizes}); the others are left out: more "
            "trials give them meaning (--letter-trials N, or more takes in the --from file)",
            style="dim",
            soft_wrap=True,
        )


def _simulates_person(name: str) -> bool:
    """A simulated backend with a person of its own (sim, mujoco): its trials run as a batch, every
    letter --letter-trials times; any other backend is a live session with a real person."""
    from cernet_cli.robot.registry import get_backend_class

    f = get_backend_class(name).features
    return bool(f.simulated and f.can_demonstrate)


def _live(mem, backend, backend_opt, cfg, letters, person_draws, out, json_out, rerun="off", calibration=None, commit_at=None):
    """One live session (experiments/live_session.py), its steps shown as they come, its summary printed."""
    from rich.live import Live

    from cernet_cli.experiments.live_session import LiveSession, live_session
    from cernet_cli.robot.registry import make_backend, parse_options
    from cernet_cli.viz.logger import VizConfig, open_viz
    from cernet_cli.viz.loop import LoopViz, chain

    be = make_backend(backend, parse_options(backend_opt))
    if be.features.can_demonstrate:  # the simulated person writes the first letter asked
        letter = letters_or_all(mem, letters)[0]
        console.print(escape(f"the simulated person writes {letter!r}"))
    else:
        letter = None
        console.print("[bold]move the arm[/] along a letter; Ctrl-C stops")
    title = f"cernet infer --live --backend {backend}"
    vz = open_viz(rerun, config=VizConfig(classes=mem.classes, title=title, console=console))
    hook = LoopViz(vz, be, mode="infer, live") if vz.enabled else None
    with vz, Live(console=console, refresh_per_second=10, transient=False) as view:
        settings = LiveSession(
            cfg,
            calibration,
            letter,
            person_draws,
            commit_at,
            out,
            on_letter=hook and (lambda name, path: hook.on_letter(name, truth=path)),
            on_step=chain(lambda t, r: view.update(_top_table(r, mem.classes)), hook and hook.on_infer_step),
        )
        rec = live_session(mem, be, settings)
    if not rec.results:
        console.print("[yellow]no step observed[/]")
        return {}
    _print_live(rec.summary)
    write_json(json_out, rec.summary)
    return rec.summary


def _print_live(summary: dict) -> None:
    """The live trial's decision (with --commit-at) and its last step's Top-1/2 and latency."""
    c = summary.get("commit")
    if c is not None:
        stdout.print(
            escape(
                f"committed to {c['label']!r} at step {c['step']} (p {c['p']:.2f})"
                + ("" if c["reached"] else f": p never reached {c['threshold']:g}, the last step's top class")
            )
        )
    stdout.print(
        escape(
            f"Top-1 {summary['top1']}  Top-2 {summary['top2']}  MSE {summary['mse']:.2e}  step p50 {summary['step_ms_p50']:.1f} ms "
            f"p99 {summary['step_ms_p99']:.1f} ms"
        )
    )
