"""`cernet train`: train CERNet (several seeds side by side) on a trajectory dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from cernet_cli import constants as K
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
from cernet_cli.progress import StepProgress, fmt_time, train_callback

# a bare `cernet train` (minutes on two cores) and --paper (the paper's protocol, hours)
DEFAULT_PRESET, DEFAULT_SEEDS, DEFAULT_EPOCHS = "E", 1, 1500
SHORT_RUN_LR = 1e-2        # better than 3e-3 up to ~2,000 epochs (README "Training"); explicit --epochs keep 3e-3
PROJECT_AFTER_S, PROJECT_AFTER_EPOCHS = 3.0, 20


def train_defaults(preset, seeds, epochs, lr, paper: bool):
    """(preset, seeds, epochs, lr): what was given, else the bare default or --paper's protocol."""
    short = epochs is None and not paper           # the bare default's short run: a faster rate
    preset = preset or ("F" if paper else DEFAULT_PRESET)
    seeds = seeds or (K.SEEDS if paper else DEFAULT_SEEDS)
    epochs = epochs or (K.EPOCHS if paper else DEFAULT_EPOCHS)
    if lr is None:
        lr = SHORT_RUN_LR if short else K.LEARNING_RATE
    return preset, seeds, epochs, lr


def projected_progress(bar: StepProgress, epochs: int):
    """The progress callback, which also prints the projected time once a few epochs are timed
    (the first epoch is left out of the rate: it pays for warm-up)."""
    import time
    inner, state = train_callback(bar), {"t1": None, "said": False}

    def progress(done, loss, best):
        inner(done, loss, best)
        now = time.perf_counter()
        if done == 1:
            state["t1"] = now
        if state["said"] or state["t1"] is None or done >= epochs:
            return
        timed = now - state["t1"]
        if done - 1 >= PROJECT_AFTER_EPOCHS or (timed >= PROJECT_AFTER_S and done >= 3):
            state["said"] = True
            per = timed / (done - 1)
            bar.print(f"projected: {epochs:,} epochs in about {fmt_time(per * epochs)} "
                      f"({per:.3g} s/epoch, timed over epochs 2-{done})")
    return progress


def train(
    data: Annotated[str, typer.Option("--data", "-d", help="'builtin' (the built-in alphabet), a cernet .npz dataset, or a raw (K,T,3) .npy.")] = "builtin",
    preset: Annotated[Optional[str], typer.Option("--preset", "-p", help="A-F or its name (F = multi-large). Default E, or F with --paper.")] = None,
    seeds: Annotated[Optional[int], typer.Option(help="Seeds trained side by side. Default 1, or 10 with --paper.", min=1)] = None,
    epochs: Annotated[Optional[int], typer.Option(help="Training epochs. Default 1,500, or 10,000 with --paper.", min=1)] = None,
    paper: Annotated[bool, typer.Option("--paper", help="The paper's protocol: F, 10 seeds, 10,000 epochs (hours on a CPU).")] = False,
    lr: Annotated[Optional[float], typer.Option(help="Adam learning rate. Default 3e-3, or 1e-2 for the bare default's 1,500 epochs.")] = None,
    out: Annotated[Path, typer.Option("--out", help="Run folder for checkpoints (seed_NN.safetensors + .json) and run.json.")] = Path("runs/train"),
    nodes: Annotated[Optional[str], typer.Option(help="Custom layer sizes bottom->top, e.g. '120,40,20' (overrides the preset).")] = None,
    tau: Annotated[Optional[str], typer.Option(help="Custom time constants, e.g. '10,20,40'.")] = None,
    alpha: Annotated[Optional[str], typer.Option(help="Custom posterior rates, e.g. '1e-2,5e-4,5e-6'.")] = None,
    activation: Annotated[str, typer.Option(help="tanh (paper) or leaky_relu (the authors' released code).")] = "tanh",
    truncate: Annotated[Optional[int], typer.Option(help="Truncated BPTT: no gradient crosses chunks of this many steps (1 = local in time). Default: full BPTT, as the paper.", min=1)] = None,
    first_seed: Annotated[int, typer.Option(help="Seed of the first network; seeds are first_seed, first_seed+1, ...")] = 0,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace the run already in --out (a run folder is one run).")] = False,
    threads: ThreadsOpt = None,
    device: DeviceOpt = "auto",
    json_out: JsonOpt = None,
):
    """Train CERNet by BPTT on Eq. 7 (Adam, clipping 1.0, lowest-loss epoch kept).

    A bare [bold]cernet train[/] trains E, 1 seed, 1,500 epochs (minutes); [bold]--paper[/] is
    the paper's protocol (F, 10 seeds, 10,000 epochs). Options given override either.

    Example: [bold]cernet train --paper --out runs/F[/]

    Ctrl-C stops early and still writes the best checkpoints so far.
    """
    from cernet_cli.compute import choose_threads, model_work
    from cernet_cli.model.network import ModelConfig, n_params
    from cernet_cli.training.bptt_adam import check_settings
    from cernet_cli.training.bptt_adam import train as train_api

    with friendly_errors():
        preset, seeds, epochs, lr = train_defaults(preset, seeds, epochs, lr, paper)
        if activation not in ("tanh", "leaky_relu"):
            raise typer.BadParameter("--activation must be tanh or leaky_relu")
        cfg = ModelConfig.from_preset(preset, activation=activation)
        if nodes or tau or alpha:
            def lst(s, default, typ):
                return [typ(v) for v in s.split(",")] if s else list(default)
            n = lst(nodes, cfg.nodes, int)
            cfg = ModelConfig(n, lst(tau, cfg.tau[: len(n)], float), lst(alpha, cfg.alpha[: len(n)], float),
                              activation=activation, preset=None)
        check_settings(cfg, lr)                     # NaN/inf rates: refused before anything starts
        from cernet_cli.data.dataset import load_dataset
        ds = load_dataset(data)                      # bad data: one clear error before anything starts
        dev = resolve_device(device)
        nthreads, _ = choose_threads(model_work(cfg.nodes, seeds, len(ds)), threads)
        with run_folder(out, overwrite), StepProgress("train", epochs, console) as bar:
            console.print(f"training {cfg.preset or 'custom'} {cfg.nodes} ({n_params(cfg):,} params), "
                          f"{seeds} seed(s) x {epochs} epochs on {data} ({dev}, {nthreads} thread(s)), lr {lr:g}"
                          + (f", BPTT truncated to {truncate} step(s)" if truncate else "") + f" -> {out}")
            progress = projected_progress(bar, epochs)
            res = train_api(ds, cfg, seeds=seeds, epochs=epochs, lr=lr, out=out, device=dev,
                            seed_offset=first_seed, progress=progress, truncate=truncate, threads=threads)
        s = res.summary()
        s["data"] = data
        best = min(s["seeds"], key=lambda r: r["min_loss"])
        if res.interrupted:
            console.print(f"[yellow]interrupted after {res.epochs_done} epochs[/]; best checkpoints so far are in {out}")
        console.print(f"best seed {best['seed']}: min loss {best['min_loss']:.3e} at epoch {best['best_epoch']} "
                      f"({res.wall_s:.1f} s, {s['epochs_per_s']:.1f} epochs/s) -> {out}")
        write_json(json_out, s)
        if res.interrupted:
            raise stopped_exit()
