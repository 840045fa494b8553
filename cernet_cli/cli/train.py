"""`cernet train`: train CERNet (several seeds side by side) on a trajectory dataset."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from cernet_cli import constants as K
from cernet_cli.cli.common import DeviceOpt, JsonOpt, ThreadsOpt, console, friendly_errors, resolve_device, write_json


class Schedule(str, Enum):
    constant = "constant"
    cosine = "cosine"
    onecycle = "onecycle"


def train(
    data: Annotated[str, typer.Option("--data", "-d", help="'builtin' (the built-in alphabet), a cernet .npz dataset, or a raw (K,T,3) .npy.")] = "builtin",
    preset: Annotated[str, typer.Option("--preset", "-p", help="A-F or its name (F = multi-large); see the README table.")] = "F",
    seeds: Annotated[int, typer.Option(help="How many seeds to train side by side (one batched computation).", min=1)] = 1,
    epochs: Annotated[int, typer.Option(help="Training epochs (the paper: 10,000).", min=1)] = K.EPOCHS,
    lr: Annotated[float, typer.Option(help="Adam learning rate (the paper gives none).")] = K.LEARNING_RATE,
    out: Annotated[Path, typer.Option("--out", help="Run folder for checkpoints (seed_NN.safetensors + .json) and run.json.")] = Path("runs/train"),
    nodes: Annotated[Optional[str], typer.Option(help="Custom layer sizes bottom->top, e.g. '120,40,20' (overrides the preset).")] = None,
    tau: Annotated[Optional[str], typer.Option(help="Custom time constants, e.g. '10,20,40'.")] = None,
    alpha: Annotated[Optional[str], typer.Option(help="Custom posterior rates, e.g. '1e-2,5e-4,5e-6'.")] = None,
    activation: Annotated[str, typer.Option(help="tanh (paper) or leaky_relu (the authors' released code).")] = "tanh",
    truncate: Annotated[Optional[int], typer.Option(help="Truncated BPTT: no gradient crosses chunks of this many steps (1 = local in time). Default: full BPTT, as the paper.", min=1)] = None,
    schedule: Annotated[Schedule, typer.Option(help="Learning-rate schedule: constant (--lr every epoch), cosine (linear warm-up over --warmup epochs, then cosine to 0) or onecycle (--lr/25 rising to --lr over --warmup epochs, default 30%, then cosine to --lr*1e-4).")] = Schedule.constant,
    warmup: Annotated[int, typer.Option(help="Warm-up epochs of the cosine / onecycle schedules.", min=0)] = 0,
    alpha_decay: Annotated[Optional[float], typer.Option(help="The released code's feedback schedule: every alpha falls linearly to 0 at this fraction of the epochs (it used 0.8). Default: constant alpha.", min=0.0, max=1.0)] = None,
    first_seed: Annotated[int, typer.Option(help="Seed of the first network; seeds are first_seed, first_seed+1, ...")] = 0,
    threads: ThreadsOpt = None,
    device: DeviceOpt = "auto",
    json_out: JsonOpt = None,
):
    """Train CERNet by BPTT on Eq. 7 (Adam, clipping 1.0, lowest-loss epoch kept).

    Example: [bold]cernet train --data builtin --preset F --seeds 10 --epochs 10000 --out runs/F[/]

    Ctrl-C stops early and still writes the best checkpoints so far.
    """
    from cernet_cli.compute import choose_threads, model_work
    from cernet_cli.model.network import ModelConfig, n_params
    from cernet_cli.training.bptt_adam import train as train_api

    with friendly_errors():
        if activation not in ("tanh", "leaky_relu"):
            raise typer.BadParameter("--activation must be tanh or leaky_relu")
        cfg = ModelConfig.from_preset(preset, activation=activation)
        if nodes or tau or alpha:
            def lst(s, default, typ):
                return [typ(v) for v in s.split(",")] if s else list(default)
            n = lst(nodes, cfg.nodes, int)
            cfg = ModelConfig(n, lst(tau, cfg.tau[: len(n)], float), lst(alpha, cfg.alpha[: len(n)], float),
                              activation=activation, preset=None)
        from cernet_cli.data.dataset import load_dataset
        ds = load_dataset(data)                      # bad data: one clear error before anything starts
        dev = resolve_device(device)
        nthreads, _ = choose_threads(model_work(cfg.nodes, seeds, len(ds)), threads)
        console.print(f"training {cfg.preset or 'custom'} {cfg.nodes} ({n_params(cfg):,} params), "
                      f"{seeds} seed(s) x {epochs} epochs on {data} ({dev}, {nthreads} thread(s)), lr {lr:g}"
                      + (f", BPTT truncated to {truncate} step(s)" if truncate else "")
                      + (f", {schedule.value} schedule (warm-up {warmup})" if schedule != Schedule.constant else "")
                      + (f", alpha -> 0 at {alpha_decay:g} of the epochs" if alpha_decay else "") + f" -> {out}")
        with Progress(TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                      TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False) as bar:
            task = bar.add_task("train", total=epochs, info="")

            def progress(done, loss, best):
                if done % 10 == 0 or done == epochs:
                    bar.update(task, completed=done, info=f"loss {loss.mean():.2e}  best {best.min():.2e}")

            res = train_api(ds, cfg, seeds=seeds, epochs=epochs, lr=lr, out=out, device=dev,
                            seed_offset=first_seed, progress=progress, truncate=truncate, threads=threads,
                            schedule=schedule.value, warmup=warmup, alpha_decay=alpha_decay)
        s = res.summary()
        s["data"] = data
        best = min(s["seeds"], key=lambda r: r["min_loss"])
        if res.interrupted:
            console.print(f"[yellow]interrupted after {res.epochs_done} epochs[/]; best checkpoints so far are in {out}")
        console.print(f"best seed {best['seed']}: min loss {best['min_loss']:.3e} at epoch {best['best_epoch']} "
                      f"({res.wall_s:.1f} s, {s['epochs_per_s']:.1f} epochs/s) -> {out}")
        write_json(json_out, s)
        if res.interrupted:
            raise typer.Exit(130)
