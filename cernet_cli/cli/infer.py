"""`cernet infer`: online class inference (by synthesis, or the paper's past reconstruction), with its confidence signal."""

from __future__ import annotations

import enum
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
    new_spelling,
    ranged,
    write_json,
)
from cernet_cli.cli.common import out as stdout
from cernet_cli.inference.config import Hypotheses, Init, Kernel, Method, Optimizer, Param, Regen
from cernet_cli.progress import StepProgress, heartbeat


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


class Recipe(str, enum.Enum):
    default = "default"
    paper = "paper"
    release = "release"
    reference = "reference"  # the release's old name


# InferConfig fields a recipe sets; an option given on the command line still wins
RECIPE_FIELDS = (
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
RECIPE_FIELDS += ("refine", "refine_top", "refine_prior")  # inference/refine.py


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
            help="Simulated trials per letter (sim backend): each a fresh random C start and a fresh demonstration.",
            **ranged("count"),
        ),
    ] = 10,
    letters: Annotated[
        Optional[str], typer.Option("--letters", "-l", help="Letters to run, e.g. 'abc' (default: every class).")
    ] = None,
    variation: Annotated[
        str, typer.Option(help="Simulated demonstrator variation: none|low|human|high or a gain on 'human'.")
    ] = "human",
    reference: Annotated[
        str,
        typer.Option(
            help="Trajectories the simulated person follows (and the DTW templates): 'auto' (the model's training data), 'builtin' or a dataset path."
        ),
    ] = "auto",
    live: Annotated[
        bool, typer.Option("--live", help="One live trial through the control loop (default for every backend but sim).")
    ] = False,
    recipe: Annotated[
        Recipe,
        typer.Option(
            help="default: the options below as given | paper: the paper's text (sgd on raw C, alpha_c 2.5e-2, W 50) | release (formerly reference): the authors' released rule (whole past, 15 iterations, local C step alpha_c 1000 multi / 40 single on raw C, C0 = 0.05 N(0,1); inference/release.py). Options given on the command line override a recipe."
        ),
    ] = Recipe.default,
    method: Annotated[
        Method,
        typer.Option(
            help="synthesis: one regenerated hypothesis per class (or per training demo), re-timed, lowest elastic reconstruction error wins, calibrated p(class) | past: the paper's past reconstruction (gradient steps on C; --alpha-c ... --kernel)."
        ),
    ] = Method.synthesis,
    hypotheses: Annotated[
        Hypotheses,
        typer.Option(
            help="synthesis: onehot (one per class) | demos (one fitted C per training demo) | both | auto (demos when the calibration has them)."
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
    seed: Annotated[int, typer.Option(help="Seed of the C starts and the simulated demonstrations.")] = 0,
    model_seed: SeedSelOpt = None,
    out: Annotated[
        Optional[Path],
        typer.Option("--out", help="Folder for trials.npz (final C, Top-1/Top-2, MSE, C history) and the figures."),
    ] = None,
    rerun: RerunOpt = "off",
    json_out: JsonOpt = None,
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
    from cernet_cli.model.memory import load_model

    with friendly_errors():
        from cernet_cli.cli.common import check_output_dir
        from cernet_cli.compute import apply_threads

        check_output_dir(out)  # before the work (None: no --out)
        apply_threads(0)  # per-step loops: one thread (cernet_cli.compute)
        recipe = Recipe(new_spelling("--recipe", recipe.value))
        mem = load_model(model, seed=model_seed)
        cfg = _config(ctx, recipe, mem.net.n_layers, seed)
        cal = _calibration(mem, cfg, calibrate)
        if from_file is None and (live or backend != "sim"):
            return _live(
                mem,
                backend,
                backend_opt,
                cfg,
                letters,
                reference,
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
            reference,
            cfg,
            dtw,
            seed,
            out,
            json_out,
            rerun=rerun,
            calibration=cal,
            commit_at=commit_at,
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
    cfg = _config(_Defaults(infer), Recipe.default, mem.net.n_layers, seed)
    return cfg, _calibration(mem, cfg, None)


def print_batch(rec) -> None:
    """What `cernet infer` prints for a batch of trials (accuracy, confidence), for the examples."""
    _print_batch(rec)


def _calibration(mem, cfg, data):
    """synthesis: the stored calibration, else fitted now (on --calibrate DATA or the model's training
    data, found by path and content hash); None, with one yellow line saying why, when neither."""
    if cfg.method != "synthesis":
        return None
    from rich.markup import escape

    from cernet_cli.inference.synthesis import find_calibration

    training = None
    if data is not None:
        from cernet_cli.data.dataset import load_dataset
        from cernet_cli.data.provenance import check_classes

        training = load_dataset(data)
        check_classes(mem, training, f"--calibrate {data}")
        from cernet_cli.inference.synthesis import calibration_path

        p = calibration_path(mem)
        if p is not None and p.exists():
            p.unlink()  # refit on the data asked for
    cal, why = find_calibration(mem, cfg, training, log=lambda m: console.print(f"[dim]{escape(m)}[/]"))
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


def _config(ctx: typer.Context, recipe: Recipe, n_layers: int, seed: int):
    """The InferConfig of ``recipe``, with the options given on the command line on top."""
    from cernet_cli.inference.release import recipe_config

    def value(v):
        return v.value if isinstance(v, enum.Enum) else v

    p = ctx.params
    if recipe == Recipe.default:
        offset_prior = p["offset_prior"] if p["offset"] and p["cost"] == "grid" else None
        return recipe_config("default", n_layers, seed=seed, offset_prior=offset_prior, **{n: value(p[n]) for n in RECIPE_FIELDS})
    given = {}
    for n in RECIPE_FIELDS:
        src = ctx.get_parameter_source(n)
        if src is not None and src.name == "COMMANDLINE":
            given[n] = value(p[n])
    return recipe_config(recipe.value, n_layers, seed=seed, **given)


def _batch(
    mem,
    model,
    backend,
    backend_opt,
    from_file,
    letter_trials,
    letters,
    variation,
    reference,
    cfg,
    dtw,
    seed,
    out,
    json_out,
    rerun="off",
    calibration=None,
    commit_at=None,
):
    from cernet_cli.data.dataset import DatasetError, load_dataset
    from cernet_cli.data.reference import reference_for
    from cernet_cli.experiments.recognise import recognise, recorded_trials, simulated_trials
    from cernet_cli.robot.registry import make_backend, parse_options

    if from_file is not None and reference == "auto":  # recorded trials need no reference (replay, DTW only)
        try:
            ref = reference_for(mem, reference)
        except DatasetError:
            ref = None
    else:
        ref = reference_for(mem, reference)
    if from_file is not None:
        trials = recorded_trials(load_dataset(from_file), str(from_file))
    else:
        robot = make_backend(backend, parse_options(backend_opt))
        if not robot.features.can_demonstrate:
            raise DatasetError(
                f"--letter-trials needs a backend with a built-in demonstrator (sim), not {backend!r}; "
                "use --live for a robot or --from a recording"
            )
        labels = [l for l in letters_or_all(mem, letters) for _ in range(letter_trials)]
        console.print(f"simulating {len(labels)} demonstrations (variation {variation}, seed {seed}) ...")
        with heartbeat("simulating demonstrations", console=console):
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
    with StepProgress("infer", observed.shape[1], console, transient=True) as bar:
        rec = recognise(
            mem,
            trials,
            cfg,
            reference=ref,
            dtw=dtw,
            calibration=calibration,
            commit_at=commit_at,
            progress=lambda d, T: bar.update(d),
        )
    _replay(rerun, mem, rec, ref)
    if rec.stats is None:
        console.print("[yellow]labels are not classes of this model: predictions only, no accuracy[/]")
    if out is not None:
        console.print(f"[dim]wrote {escape(str(rec.save(out)))}[/]")
    summary = {"model": str(model), "config": cfg.to_dict(), **rec.summary()}
    _print_batch(rec)
    write_json(json_out, summary)
    return summary


def _weight_text(cfg, calibration) -> str:
    """'3 (fitted)' or the weight asked for."""
    from cernet_cli.inference.synthesis import scoring_config

    w = scoring_config(cfg, calibration).velocity_weight
    return f"{w:g}" + (" (fitted)" if cfg.velocity_weight is None and calibration is not None else "")


def _replay(rerun, mem, rec, ref):
    """Batched trials, replayed into Rerun one after the other."""
    from cernet_cli.viz.logger import open_viz

    vz = open_viz(rerun, classes=mem.classes, title=f"cernet infer ({rec.trials.source})", console=console)
    with vz:
        for b, label in enumerate(rec.trials.labels if vz.enabled else []):
            r = ref.trajectories[ref.classes.index(label)] if ref is not None and label in ref.classes else None
            vz.replay(
                label,
                rec.trials.observed[b],
                rec.result.C_history[b],
                rec.result.mse_history[b],
                mode=f"trial {b + 1}",
                reference=r,
            )


def _print_batch(rec):
    stats, labels = rec.stats, rec.trials.labels
    if stats is None:
        for l, a, b, m in zip(labels, rec.top1, rec.top2, rec.result.mse):
            stdout.print(escape(f"{l}: Top-1 {a}  Top-2 {b}  MSE {m:.2e}"))
        return
    c = stats["confidence"]
    stdout.print(
        f"Top-1 {stats['top1']:.3f}  Top-2 {stats['top2']:.3f}  (paper {K.PAPER_TOP1:.2f} / {K.PAPER_TOP2:.2f}), "
        f"{len(labels)} trials, {rec.result.wall_s:.1f} s"
    )
    stdout.print(
        "Top-1/2 observed "
        + "  ".join(f"{r['fraction']:.0%} {r['top1']:.2f}/{r['top2']:.2f}" for r in stats["accuracy_vs_fraction"])
    )
    if rec.dtw_nn:
        stdout.print(
            "DTW NN Top-1     "
            + "  ".join(f"{r['fraction']:.0%} {r['top1']:.2f}" for r in rec.dtw_nn)
            + "   (open-end "
            + "  ".join(f"{r['top1']:.2f}" for r in rec.dtw_nn_open_end or [])
            + ")"
        )
    if stats.get("calibration"):

        def f(v):
            return "n/a" if v is None else f"{v:.2f}"

        stdout.print("confidence (p of the top class; ECE ~: what perfectly calibrated confidences would score on these trials)")
        for r in stats["calibration"]:
            stdout.print(
                f"  {r['fraction']:>4.0%}: AUROC {f(r['auroc'])}  ECE {r['ece']:.3f} (~{r['ece_floor']:.3f}, "
                f"p {r['ece_p']:.2f}{': more than noise' if r['ece_p'] < 0.05 else ''})  Brier {r['brier']:.3f}"
            )
    if stats.get("early"):
        e = stats["early"]
        stdout.print(
            f"commit at p >= {e['threshold']:g}: accuracy {e['accuracy']:.3f}, earliness {e['earliness']:.2f}, "
            f"harmonic mean {e['harmonic_mean']:.3f}"
        )
    _print_confidence(c)


def _print_confidence(c):
    """Medians, tests and AUROC, each with its n; "n/a" and a plain warning below the minimum n."""
    from cernet_cli.metrics.recognition import GROUP_NAMES, MIN_GROUP_N, pair_label, small_sample_notes

    g = c["groups"]
    stdout.print("MSE median: " + ", ".join(f"{GROUP_NAMES[k]} {v['median']:.2e} (n={v['n']})" for k, v in g.items() if v["n"]))
    for k, v in c["mann_whitney_u"].items():
        ok = v.get("enough", min(v["n"]) >= MIN_GROUP_N) and v["U"] is not None
        stdout.print(
            f"Mann-Whitney U, {pair_label(k)} (n={v['n'][0]}, {v['n'][1]}): "
            + (f"U={v['U']:.0f} p={v['p']:.2g}" if ok else "n/a")
        )
    n = c.get("auroc_n", [0, 0])
    ok = c["auroc_top1_correct"] is not None and c.get("auroc_enough", min(n) >= MIN_GROUP_N)
    stdout.print(f"AUROC, Top-1 correct vs not (n={n[0]}, {n[1]}): " + (f"{c['auroc_top1_correct']:.3f}" if ok else "n/a"))
    if small_sample_notes(c):
        console.print(
            f"[yellow]small sample:[/] n/a marks a statistic with a group under {MIN_GROUP_N} trials; "
            "more trials give it meaning (--letter-trials N, or more takes in the --from file)."
        )


def _live_summary(mem, backend, cfg, obs, results, calibration, commit_at, out) -> dict:
    """The live trial's summary (and its commit-at decision) on screen, its steps in ``out/live.npz``."""
    last = results[-1]
    import numpy as np

    from cernet_cli.metrics.calibration import commit_steps, latency_ms

    ms = np.array([r.step_ms for r in results])
    summary = {
        "backend": backend,
        "steps": len(results),
        "top1": last.top1,
        "top2": last.top2,
        "mse": last.mse,
        "top3": last.labels[:3],
        "C": last.C.tolist(),
        **latency_ms(ms),
        "config": cfg.to_dict(),
        "method": cfg.method,
    }
    if cfg.method == "synthesis":
        from cernet_cli.inference.synthesis import scoring_config, temperature_curve, temperature_report

        summary["calibrated"] = calibration is not None and cfg.temperature is None
        summary["velocity_weight"] = scoring_config(cfg, calibration).velocity_weight  # the one the cost used
        summary["temperature"], summary["temperature_curve"] = temperature_report(
            temperature_curve(cfg, calibration), calibration
        )
    if commit_at is not None:  # the first step whose top probability reached P
        (i,), (hit,) = commit_steps([r.scores[0] for r in results], commit_at)
        summary["commit"] = {
            "threshold": commit_at,
            "step": int(i) + 1,
            "earliness": (int(i) + 1) / len(results),
            "label": results[i].top1,
            "p": float(results[i].scores[0]),
            "reached": bool(hit),
        }
        stdout.print(
            escape(
                f"committed to {results[i].top1!r} at step {i + 1} (p {results[i].scores[0]:.2f})"
                + ("" if hit else f": p never reached {commit_at:g}, the last step's top class")
            )
        )
    stdout.print(
        escape(
            f"Top-1 {last.top1}  Top-2 {last.top2}  MSE {last.mse:.2e}  step p50 {summary['step_ms_p50']:.1f} ms "
            f"p99 {summary['step_ms_p99']:.1f} ms"
        )
    )
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        from cernet_cli.files import atomic_write

        arrays = dict(
            observed=obs,
            C_history=np.stack([r.C for r in results]),
            mse_history=np.array([r.mse for r in results]),
            step_ms=ms,
            classes=np.array(mem.classes, dtype=str),
        )
        atomic_write(out / "live.npz", lambda tmp: np.savez(tmp, **arrays), suffix=".npz")  # never half a file
    return summary


def _live(mem, backend, backend_opt, cfg, letters, reference, out, json_out, rerun="off", calibration=None, commit_at=None):
    from rich.live import Live

    from cernet_cli.data.reference import reference_array, reference_for
    from cernet_cli.inference.live import recognise_live
    from cernet_cli.robot.loop import session
    from cernet_cli.robot.registry import make_backend, parse_options

    be = make_backend(backend, parse_options(backend_opt))
    ref_traj = None
    if be.features.can_demonstrate:  # the simulated person writes the first letter asked
        lab = letters_or_all(mem, letters)[0]
        ref_traj = reference_array(reference_for(mem, reference), [lab], mem.steps)[0]
        console.print(escape(f"the simulated person writes {lab!r}"))
    else:
        console.print("[bold]move the arm[/] along a letter; Ctrl-C stops")
    from cernet_cli.viz.logger import open_viz
    from cernet_cli.viz.loop import LoopViz, chain

    vz = open_viz(rerun, classes=mem.classes, title=f"cernet infer --live --backend {backend}", console=console)
    hook = LoopViz(vz, be, mode="infer, live") if vz.enabled else None
    with vz, session(be), Live(console=console, refresh_per_second=10, transient=False) as view:
        if hook is not None:
            hook.on_letter(lab if ref_traj is not None else "live", reference=ref_traj)
        obs, results = recognise_live(
            mem,
            be,
            cfg,
            reference=ref_traj,
            calibration=calibration,
            on_step=chain(lambda t, r: view.update(_top_table(r, mem.classes)), hook and hook.on_infer_step),
        )
    if not results:
        console.print("[yellow]no step observed[/]")
        return {}
    summary = _live_summary(mem, backend, cfg, obs, results, calibration, commit_at, out)
    write_json(json_out, summary)
    return summary
