"""`cernet train`: train CERNet (several seeds side by side) on a trajectory dataset."""

from __future__ import annotations

import inspect
import re
from pathlib import Path
from typing import Annotated, Optional

import typer

from cernet_cli.cli.common import (
    DeviceOpt,
    JsonOpt,
    ThreadsOpt,
    console,
    friendly_errors,
    resolve_device,
    run_folder,
    stopped_exit,
    write_json,
)
from cernet_cli.progress import StepProgress, fmt_time, heartbeat, train_callback

FIDELITY_HINT_ABOVE = 0.5  # a per-take memory less faithful than this gets the --epochs-scale hint (issue 23's goal)
MORE_TAKES_HINT_BELOW = 5  # a file with fewer takes of some letter gets the more-takes hint (docs/inference.md)
PROJECT_AFTER_S, PROJECT_AFTER_EPOCHS = 10.0, 20  # and at least 5 % of the epochs: early rates are noisy


def projected_progress(bar: StepProgress, epochs: int, scalable: bool = False):
    """The progress callback, which also prints the projected time once a few epochs are timed
    (the first epoch is left out of the rate: it pays for warm-up); ``scalable`` (the epochs were
    chosen from the data): with what --epochs-scale 0.5 and 2 would take."""
    import time

    inner, state = train_callback(bar), {"t1": None, "d1": 0, "said": False}

    def progress(done, loss, best):
        inner(done, loss, best)
        now = time.perf_counter()
        if state["t1"] is None:  # epoch 1, or the first one after --resume
            state["t1"], state["d1"] = now, done
            return
        if state["said"] or done >= epochs:
            return
        timed, n = now - state["t1"], done - state["d1"]
        if n >= max(PROJECT_AFTER_EPOCHS, epochs // 20) or (timed >= PROJECT_AFTER_S and n >= 2):
            state["said"] = True
            per = timed / n
            left = epochs - state["d1"] + 1  # all of them, or those left after --resume
            progress.projected_s = per * left
            trade = (
                f"; --epochs-scale 0.5: about {fmt_time(per * epochs / 2)}, 2: about {fmt_time(per * epochs * 2)}"
                if scalable
                else ""
            )
            bar.print(
                f"projected: {left:,} epochs in about {fmt_time(per * left)} "
                f"({per:.3g} s/epoch, timed over epochs {state['d1'] + 1}-{done}){trade}"
            )

    progress.projected_s = None
    return progress


METAVAR = {"int": "INTEGER", "float": "FLOAT", "ints": "LIST", "floats": "LIST", "level": "LEVEL", "str": "TEXT"}
FROM_DATA = "chosen from the data"  # the help's default of an option training.recipe.auto_recipe fills
# the options the recipe fills (its keys), and those whose None means "declared on the field"
# (TrainOption.auto, applied by training.config.resolve)
RECIPE_FIELDS = ("preset", "nodes", "tau", "alpha", "epochs", "lr", "schedule", "alpha_decay_at", "take_codes", "batch")
RECIPE_FIELDS += ("prefix_loss", "prefix_share")
SHOWN = {
    "activation": "tanh; leaky_relu with --rule release",
    "seeds": "1; 10 with --paper",
    "warmup": "0",
    "truncate": "full BPTT",
    "augment": "no augmentation",
    "clamp": "on",
}
DEFAULT_SENTENCE = re.compile(r"\s*\bDefault\b.*$", re.S)  # the config's help ends with its default, if it states one


def shown_default(name: str, o, default) -> str:
    """The default `cernet train --help` shows for an option: what a bare run uses."""
    if name in RECIPE_FIELDS:
        extra = {
            "preset": "; E with --rule release, F with --paper",
            "epochs": "; 1,500 with --rule release, 10,000 with --paper",
            "lr": "; 3e-3 with --epochs or --paper; --rule release: the released per-group rates",
        }
        return FROM_DATA + ", the start line says what" + extra.get(name, "")
    if name in SHOWN:
        return SHOWN[name]
    if o.kind == "bool" or o.on_off:
        return "on" if default else "off"
    if default is None:
        return o.none_means
    return f"{default:,}" if isinstance(default, int) else f"{default:g}" if isinstance(default, float) else str(default)


def option_help(name: str, o) -> str:
    """The config's help, without its own statement of the default where the help shows another
    (the one a bare run uses)."""
    return DEFAULT_SENTENCE.sub("", o.help).strip() if name in RECIPE_FIELDS or name in SHOWN else o.help


def config_options() -> list[inspect.Parameter]:
    """`cernet train`'s options, one per field of TrainConfig / BPTTConfig / ReleaseConfig marked ``cli``
    (training/config.py): the values arrive as given (None: not given) and the config coerces them."""
    from dataclasses import MISSING, fields

    from cernet_cli.training.config import BPTTConfig, ReleaseConfig, TrainConfig

    params = []
    for cls in (TrainConfig, BPTTConfig, ReleaseConfig):
        for f in fields(cls):
            o = f.metadata.get("opt")
            if o is None or not o.cli:
                continue
            names = [o.flag or "--" + f.name.replace("_", "-")] + ([o.short] if o.short else [])
            shown = shown_default(f.name, o, f.default if f.default is not MISSING else f.default_factory())
            if o.kind == "bool" or o.on_off:
                info = typer.Option(*names, help=option_help(f.name, o), show_default=shown)
                typ = Optional[bool]
            else:
                meta = "[" + "|".join(o.choices) + "]" if o.choices else METAVAR[o.kind]
                info = typer.Option(*names, help=option_help(f.name, o), metavar=meta, show_default=shown)
                typ = Optional[str]
            params.append(
                inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=Annotated[typ, info])
            )
    return params


def _command(
    ctx: typer.Context, paper, rule, out, overwrite, resume, threads, device, json_out, calibrate, old_alpha_decay, **given
):
    """Train CERNet: by BPTT on Eq. 7 (Adam, clipping 1.0, lowest-loss epoch kept), or by the
    authors' released regime (--rule release: local deltas, last epoch kept).

    A bare [bold]cernet train[/] chooses its recipe from the data's size (each option given overrides
    its part; an explicit --epochs keeps lr 3e-3, constant, no take codes): tanh, 1 seed, lr 1.5e-2; one take per
    class: C (300 units), 2,000 epochs; several takes of a class: one layer of 100 units (--nodes 100
    --tau 10 --alpha 1e-2; a --preset or --nodes given replaces it), a learnt class vector per take (--take-codes),
    --alpha-decay-at 0.5, --schedule hold, half the loss weighting the first steps most (--prefix-loss
    --prefix-share 0.5: recognition scores prefixes; --no-prefix-loss regenerates whole takes more
    faithfully), and 93.6M / (takes x steps) full-batch epochs rounded to 100 (at most 12,000); where
    that is under 9,000, mini-batches of 39 (--batch 39) at lr 2e-2 with --alpha-decay-at 0.25 for
    71.5M / (takes x steps) epochs (at least 300). What each gives, and in how long: docs/evaluation.md
    "Memory fidelity and defaults from the data". A seed whose loss
    blows up goes back to its best weights (--no-recover: not). [bold]--epochs-scale K[/]: the same
    recipe K times longer (or shorter), for a memory closer to each take.
    [bold]--paper[/]: F, 10 seeds, 10,000 epochs. It ends with the memory fidelity (docs/evaluation.md).

    Examples:
      [bold]cernet train --paper --out runs/F[/]
      [bold]cernet train --data builtin --preset F --seeds 10 --epochs 10000 --out runs/F[/]
      [bold]cernet train --rule release --preset F --seeds 10 --first-seed 1 --out runs/F_ref[/]
      [bold]cernet train --rule release --learn-upper-recurrent --preset F --out runs/F_ref_upper[/]   (one switch ablated)

    Ctrl-C stops early and still writes the checkpoints so far; [bold]--resume[/] goes on from
    where it stopped, with the options the run was started with (options given must agree).
    """
    import cernet_cli.training.loop as L
    import cernet_cli.training.parts as T
    from cernet_cli.compute import choose_threads
    from cernet_cli.model.network import n_params

    with friendly_errors():
        if resume and overwrite:
            raise ValueError("--resume and --overwrite contradict each other: choose one")
        from cernet_cli.training.config import rule_name

        _refuse_old_flags(old_alpha_decay)
        rule = rule_name(rule) if rule is not None else None  # --rule reference: one line naming --rule release
        config = cli_config(
            rule,
            given,
            paper,
            threads,
            device.value if hasattr(device, "value") else device,
            saved_config(out) if resume else None,
        )
        from cernet_cli.data.dataset import load_dataset

        ds = load_dataset(config.data)  # bad data: one clear error before anything starts
        from cernet_cli.training.config import resolve

        config = resolve(config, ds)
        cfg = config.model_config()
        T.check_settings(cfg, getattr(config.rule, "lr", None))  # a model too large: refused before anything starts
        config.device = dev = resolve_device(config.device)
        seeds, epochs = len(config.seed_list()), config.epochs
        nthreads, _ = choose_threads(T.run_work(config, cfg.nodes, len(ds)), config.threads)
        with run_folder(out, overwrite, resume=resume):  # the folder checked before any wait
            if T.gradient_kernel(config) == "numba":
                from cernet_cli.model.kernels import prepare_training_kernel

                label = "preparing the compiled training kernel (numba compiles it once per machine, then loads it in a second)"
                with heartbeat(label, console=console, start=True):
                    prepare_training_kernel(len(cfg.nodes), config.rule_name)
            with StepProgress("train", epochs, console) as bar:
                console.print(
                    f"training {cfg.preset or 'custom'} {cfg.nodes} ({n_params(cfg):,} params), "
                    f"{seeds} seed(s) x {epochs} epochs on {config.data} ({dev}, {nthreads} thread(s)), "
                    f"{describe(config)} -> {out}"
                )
                why = chosen_line(config, ds, given, paper, resume)
                if why:
                    console.print(why, soft_wrap=True, highlight=False)
                progress = projected_progress(bar, epochs, scalable=bool(why))
                res = L.train(config, ds, out=out, progress=progress, resume=resume)
        _report(res, config.data, out, json_out, ds, progress.projected_s, calibrate)


def _refuse_old_flags(old_alpha_decay) -> None:
    """The release's switch was --alpha-decay/--no-alpha-decay: one line naming its name now."""
    if old_alpha_decay is not None:
        no = "" if old_alpha_decay else "no-"
        raise ValueError(f"--{no}alpha-decay is now --{no}alpha-x-decay (--rule release; bptt's is --alpha-decay-at)")


def chosen_line(config, ds, given: dict, paper: bool, resume: bool) -> str | None:
    """What the data's recipe chose (training.recipe) and why that many epochs, with how to trade
    time for a closer memory (--epochs-scale); None when the epochs were given (or --paper, --resume,
    the release rule: nothing was chosen from the data)."""
    from cernet_cli.training.recipe import auto_recipe, epochs_reason

    if resume or paper or given.get("epochs") is not None or config.rule_name != "bptt":
        return None
    scale = given.get("epochs_scale")
    chosen = {k: v for k, v in auto_recipe(ds).items() if given.get(k) is None and k != "epochs"}
    if given.get("preset") is not None or given.get("nodes") is not None:  # the user's network replaces the recipe's
        chosen = {k: v for k, v in chosen.items() if k not in ("preset", "nodes", "tau", "alpha")}
    shown = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in chosen.items())
    return (
        f"chosen from the data: {epochs_reason(ds)}"
        + (f", times --epochs-scale {float(scale):g} = {config.epochs:,}" if scale is not None else "")
        + (f"; {shown}" if shown else "")
        + ". More epochs, a closer memory of each take: --epochs-scale 2 trains twice as long, 0.5 half (docs/evaluation.md)"
    )


def cli_config(rule, given: dict, paper: bool, threads, device, saved):
    """The TrainConfig of the options given (None: not given), over the saved run's (--resume) or
    --paper's; options of the other rule are refused (ConfigError, one line)."""
    from cernet_cli.training.config import from_options, paper_config

    given = {k: v for k, v in given.items() if v is not None}
    given.update({k: v for k, v in (("threads", threads), ("device", device)) if v is not None})
    base = None
    if saved is not None:
        from dataclasses import replace

        if rule is not None and rule != saved.rule.name:
            raise ValueError(f"--resume: the run was started with --rule {saved.rule.name}, not {rule}")
        base = saved
        if "epochs_scale" in given:  # the saved epochs are the scaled ones: the scale given says them again
            base = replace(saved, epochs=None)  # (resolve recomputes them; a different scale is refused by the resume check)
    elif paper:
        base = paper_config(rule or "bptt")
    return from_options(rule, base=base, **given)


def config_for(ds, **given):
    """The TrainConfig a ``cernet train`` with these options would train (the others at their
    defaults, the automatic ones chosen from ``ds``): the examples train with exactly the CLI's."""
    from cernet_cli.training.config import resolve

    return resolve(cli_config(None, given, False, None, None, None), ds)


def saved_config(out: Path):
    """The config an unfinished run in ``out`` was started with (its resume state), or None."""
    from cernet_cli import readers
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.resume import META_FILE

    try:
        doc = readers.read_json(Path(out) / META_FILE, "resume state")
    except (OSError, ValueError):
        return None  # run_folder says what is wrong with the folder
    saved = doc.get("meta", {}).get("config") if isinstance(doc, dict) and isinstance(doc.get("meta"), dict) else None
    try:
        return TrainConfig.from_dict(saved) if isinstance(saved, dict) else None
    except (TypeError, ValueError):  # a tampered state: the resume check says so
        return None


def describe(config) -> str:
    """How the run trains, in one phrase (the rule's settings)."""
    r = config.rule
    if config.rule_name == "release":
        from cernet_cli.training.schedules import decay_end_epoch

        decay = (
            f"alpha_x 0.01 -> 0 at epoch {decay_end_epoch(config.epochs, r.decay_end)}" if r.alpha_x_decay else "alpha_x fixed"
        )
        return (
            f"release rule ({decay}, upper W_r {'learnt' if r.learn_upper_recurrent else 'frozen'}, "
            f"init {r.init}, deltas {'averaged' if r.mean_deltas else 'summed'}, "
            f"clamp {'[-2, 2]' if r.clamp else 'off'}, alpha_h {r.alpha_h:g}, keep {r.keep})"
        )
    return (
        f"lr {r.lr:g}"
        + (f", BPTT truncated to {r.truncate} step(s)" if r.truncate else "")
        + (f", {r.schedule} schedule (warm-up {r.warmup})" if r.schedule != "constant" else "")
        + (f", alpha -> 0 at {r.alpha_decay_at:g} of the epochs" if r.alpha_decay_at else "")
    )


def _signature():
    """``train``'s signature for typer: the hand-written options, then those of the config."""
    P = inspect.Parameter
    own = [
        P("ctx", P.POSITIONAL_OR_KEYWORD, annotation=typer.Context),
        P(
            "paper",
            P.KEYWORD_ONLY,
            default=False,
            annotation=Annotated[
                bool, typer.Option("--paper", help="The paper's protocol: F, 10 seeds, 10,000 epochs (hours on a CPU).")
            ],
        ),
        P(
            "rule",
            P.KEYWORD_ONLY,
            default=None,
            annotation=Annotated[
                Optional[str],
                typer.Option(
                    metavar="[bptt|release]",
                    help="bptt: back-propagation through time on Eq. 7 (the paper's text) | release: the authors' released regime (local deltas, no backprop; training/rules/release.py). Default bptt, or the run's with --resume.",
                ),
            ],
        ),
        P(
            "out",
            P.KEYWORD_ONLY,
            default=Path("runs/train"),
            annotation=Annotated[
                Path, typer.Option("--out", help="Run folder for checkpoints (seed_NN.safetensors + .json) and run.json.")
            ],
        ),
        P(
            "overwrite",
            P.KEYWORD_ONLY,
            default=False,
            annotation=Annotated[
                bool, typer.Option("--overwrite", help="Replace the run already in --out (a run folder is one run).")
            ],
        ),
        P(
            "resume",
            P.KEYWORD_ONLY,
            default=False,
            annotation=Annotated[
                bool,
                typer.Option(
                    "--resume",
                    help="Go on with the unfinished run in --out from its last checkpoint (written every --save-every epochs and on Ctrl-C), with the options it was started with.",
                ),
            ],
        ),
        P("threads", P.KEYWORD_ONLY, default=None, annotation=ThreadsOpt),
        P("device", P.KEYWORD_ONLY, default="auto", annotation=DeviceOpt),
        P("json_out", P.KEYWORD_ONLY, default=None, annotation=JsonOpt),
        P(
            "calibrate",
            P.KEYWORD_ONLY,
            default=True,
            annotation=Annotated[
                bool,
                typer.Option(
                    "--calibrate/--no-calibrate",
                    help="At the end, calibrate recognition on the training takes and store it beside the checkpoint, "
                    "so that the first cernet infer starts at once (--no-calibrate: that infer does it).",
                ),
            ],
        ),
    ]
    old = P(
        "old_alpha_decay",
        P.KEYWORD_ONLY,
        default=None,
        annotation=Annotated[Optional[bool], typer.Option("--alpha-decay/--no-alpha-decay", hidden=True)],
    )
    return inspect.Signature(own + [old] + config_options())


def train(ctx: typer.Context, **kw):
    return _command(ctx, **kw)


train.__doc__ = _command.__doc__
train.__signature__ = _signature()
train.__annotations__ = {p.name: p.annotation for p in train.__signature__.parameters.values()}


def _report(res, data, out, json_out, ds=None, projected_s=None, calibrate: bool = False) -> None:
    s = res.summary()
    s["data"] = data
    if ds is not None and not res.interrupted:
        s["fidelity"] = _fidelity(out, ds)
    if s.get("augment"):
        console.print(f"augmented: {s['augment']}")
    best = min(s["seeds"], key=lambda r: r["min_loss"])
    if res.interrupted:
        console.print(
            f"[yellow]interrupted after {res.epochs_done} epochs[/]; checkpoints so far are in {out}; "
            "the same command with --resume goes on from here"
        )
    if res.resumed_from is not None:
        console.print(f"resumed at epoch {res.resumed_from:,}")
    released = f" (released code's loss {best['min_loss_released']:.3e})" if "min_loss_released" in best else ""
    console.print(
        f"best seed {best['seed']}: min loss {best['min_loss']:.3e}{released} at epoch {best['best_epoch']} "
        f"({res.wall_s:.1f} s, {s['epochs_per_s']:.1f} epochs/s"
        + (f"; projected {fmt_time(projected_s)}" if projected_s else "")
        + f") -> {out}"
    )
    for r in s["seeds"]:
        if r.get("went_back_at"):
            at = ", ".join(f"{e:,}" for e in r["went_back_at"])
            console.print(
                f"seed {r['seed']}: the loss blew up and it went back to its best weights {len(r['went_back_at'])}x "
                f"(epoch {at}), at half the step each time (--no-recover: best-so-far alone)"
            )
    s["projected_s"] = projected_s
    from cernet_cli.experiments.fidelity import LEARNT, describe

    fid = s.get("fidelity")
    per_take = bool(fid and fid.get("class_vectors") == LEARNT)
    if fid:
        console.print(describe(fid))
        if per_take and fid["ratio"] > FIDELITY_HINT_ABOVE:
            console.print(
                "a memory closer to each take: the same recipe trained longer, --epochs-scale K "
                "(PbDlib 3-shot: 0.45 at 1, 0.35 at 1.33; docs/evaluation.md)"
            )
    if calibrate and ds is not None and not res.interrupted and any(Path(out).glob("seed_*.safetensors")):
        s["calibration"] = _calibrate(out, ds)
    write_json(json_out, s)
    if res.interrupted:
        raise stopped_exit()
    hint = _more_takes_hint(ds) if ds is not None and data != "builtin" else None
    if hint:
        console.print(hint, style="dim")
    _next_commands(out, data, per_take)


def _more_takes_hint(ds) -> str | None:
    """One line when some letter of the training file has few takes: more recognise earlier."""
    from collections import Counter

    fewest = min(Counter(ds.labels).values())
    if fewest >= MORE_TAKES_HINT_BELOW:
        return None
    return (
        f"{fewest} take{'s' if fewest > 1 else ''} of a letter at the fewest: more takes recognise a letter earlier "
        "(Top-1 at 25 % of a take, PbDlib handwriting: 1 take 0.62, 3 0.77, 5 0.82, 10 0.86; the simulated person, "
        "3 -> 10: 0.67 -> 0.81). cernet record resumes its file: the same command with a larger --repeats adds takes"
    )


def _fidelity(out, ds) -> dict | None:
    """The best seed's memory fidelity on the training takes (experiments/fidelity.py)."""
    from cernet_cli.experiments.fidelity import model_fidelity
    from cernet_cli.model.memory import load_model

    if len(ds) < 2 or not any(Path(out).glob("seed_*.safetensors")):
        return None
    with heartbeat("fidelity: regenerating the training takes", console=console):
        return model_fidelity(load_model(out), ds)


def _calibrate(out, ds) -> str | None:
    """The best seed's recognition calibration, fitted now and stored beside it (cli.infer's
    ``calibrate_default``): the first `cernet infer` then starts at once."""
    from cernet_cli.cli.infer import calibrate_default
    from cernet_cli.model.memory import load_model

    console.print("recognition: calibrating the confidence on the training takes, so that cernet infer starts at once")
    p = calibrate_default(load_model(out), ds)
    return None if p is None else str(p)


def _next_commands(out, data, per_take: bool = False) -> None:
    """The last lines: what to run next with this run (``per_take``: it learnt a vector per take)."""
    import shlex

    q = shlex.quote(str(out))
    infer = (
        f"cernet infer --model {q} --letter-trials 2"
        if data == "builtin"
        else f"cernet infer --model {q} --from NEW_TAKES.npz   (takes to recognise, e.g. from cernet record)"
    )
    takes = (
        f"\n  cernet generate --model {q} --takes --out {shlex.quote(str(Path(out) / 'generate_takes'))}   (each of your takes)"
        if per_take
        else ""
    )
    console.print(
        f"next:\n  cernet generate --model {q} --out {shlex.quote(str(Path(out) / 'generate'))}{takes}\n  {infer}",
        soft_wrap=True,
        highlight=False,
    )
