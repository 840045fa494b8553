"""The training loop both rules share, and ``train``: best-so-far, checkpoints, resume, progress and Ctrl-C.

    res = train(TrainConfig(preset="F", seeds=10, rule=BPTTConfig(lr=3e-3)), "letters.npz", out="runs/F")

``train`` resolves the config (once), loads the run's data (``training.parts.RunData``) and hands
the rule of the config (``training/rules/bptt.py`` | ``training/rules/release.py``) to ``run_rule``.
A rule (the ``Rule`` protocol) is the state of one run of one training rule on an ensemble of
seeds: it initialises itself from the run's data, trains ``epoch(e)``, writes its checkpoints,
and gives and takes its resume state.  ``run_rule`` owns everything around the epochs: the
resume state every ``save_every`` epochs and on Ctrl-C / SIGTERM / SIGHUP (``training/resume.py``),
the progress callback, the last save (which a second signal cannot cut short) and run.json,
written atomically with the same "data" and "config" blocks for every rule.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable, Protocol

import numpy as np
import torch

from cernet_cli.data.dataset import Dataset, load_dataset
from cernet_cli.run_layout import RUN_JSON
from cernet_cli.training.config import TrainConfig
from cernet_cli.training.parts import RunData, TrainResult, saved_config
from cernet_cli.training.resume import ResumeError, clear_state, load_state, save_state

Progress = Callable[[int, np.ndarray, np.ndarray], None]


def train(
    config: TrainConfig,
    data: Dataset | str | Path | None = None,
    out: str | Path | None = None,
    progress: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
    resume: bool = False,
) -> TrainResult:
    """Train the run of ``config`` (a ``training.config.TrainConfig``) on ``data`` (a Dataset or a
    file the caller already has; None: ``config.data``); checkpoints and run.json to ``out`` if given.

    An option left None is auto: ``training.config.resolve`` fills it from the data's recipe, once
    (a config the caller resolved already, as ``cernet train`` does to say what trains, is taken
    as it is).  ``config.rule``: a ``BPTTConfig`` (``training/rules/bptt.py``) or a ``ReleaseConfig``, the
    authors' released regime (``training/rules/release.py``).

    On Ctrl-C the best checkpoints so far are written and the result is returned with
    ``interrupted=True`` (the caller decides whether to re-raise).  Every ``save_every`` epochs
    and on Ctrl-C the run also keeps its resume state in ``out`` (``training/resume.py``);
    ``resume=True`` continues the run from it (same settings required), exactly as if it had not
    stopped; a finished run removes it.
    """
    from cernet_cli.training.config import resolve

    if not isinstance(config, TrainConfig):
        raise TypeError(f"train(config, data=None, out=None, ...): config is a TrainConfig, not {type(config).__name__}")
    if not config.resolved:
        config.validate()
    spec = config.data if data is None else data
    ds = spec if isinstance(spec, Dataset) else load_dataset(spec)
    config = resolve(config, ds)
    if progress is None:  # the API logs through `logging` (logger cernet.progress, quiet by default)
        from cernet_cli.progress import log_progress, train_callback

        progress = train_callback(log_progress("train", config.epochs))
    if config.device == "auto":
        from cernet_cli.compute import resolve_device

        config.device = resolve_device("auto")
    run_data = RunData.load(config, ds, spec)
    if config.rule_name == "release":
        from cernet_cli.training.rules.release import ReleaseRun as rule_class
    else:
        from cernet_cli.training.rules.bptt import BPTTRule as rule_class
    out = Path(out) if out is not None else None
    rule = rule_class(config, run_data, out)
    saved = saved_config(config, run_data.identity)
    return run_rule(rule, saved, run_data.identity, out, progress, config.save_every, resume)


class Rule(Protocol):
    """One run of one training rule (``rules.bptt.BPTTRule``, ``rules.release.ReleaseRun``)."""

    epochs: int
    settings: dict  # the resume check

    def epoch(self, epoch: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Train (0-based) ``epoch``: (loss, best loss so far) per seed for the progress, or None when
        the run cannot go on (every seed diverged)."""

    def write(self, done: int, final: bool = False) -> None:
        """The checkpoints after ``done`` epochs (``final``: the last save of the run)."""

    def state(self, done: int) -> tuple[dict[str, torch.Tensor], dict]:
        """The resume state after ``done`` epochs: tensors and JSON metadata."""

    def restore(self, tensors: dict[str, torch.Tensor], meta: dict, done: int) -> None:
        """The inverse of ``state``."""

    def result(self, done: int, wall: float, interrupted: bool, resumed_from: int | None) -> TrainResult:
        """The run's result after ``done`` epochs."""

    def diverged(self, epoch: int) -> Exception:
        """The error of a run whose ``epoch`` returned None."""


def run_rule(
    rule: Rule,
    config: dict,
    identity: dict,
    out: Path | None,
    progress: Progress | None,
    save_every: int | None,
    resume: bool = False,
) -> TrainResult:
    """Train ``rule`` to its epochs (going on from the resume state in ``out`` if ``resume``)."""
    out = Path(out) if out is not None else None
    start, wall_before = 0, 0.0
    if resume:
        if out is None:
            raise ResumeError("resume needs the run folder (out) the run was writing")
        start, tensors, meta = load_state(out, rule.settings)
        rule.restore(tensors, meta, start)
        wall_before = float(meta.get("wall_s", 0.0))

    def save(done: int, wall: float) -> None:
        tensors, meta = rule.state(done)
        save_state(out, done, tensors, {**meta, "wall_s": wall, "config": config}, rule.settings)

    from cernet_cli.signals import deferred

    t0, done, interrupted, diverged = time.perf_counter(), start, False, None
    try:
        for epoch in range(start, rule.epochs):
            # an epoch is what resume counts: a stop during one (e.g. between two mini-batch
            # steps) is held until it ends, so the saved state is always that of whole epochs
            with deferred():
                losses = rule.epoch(epoch)
                if losses is not None:
                    done = epoch + 1
            if losses is None:  # every seed diverged: stop, keep the last finite weights
                diverged = epoch
                break
            if progress is not None:
                progress(done, *losses)
            if save_every and done % save_every == 0:
                rule.write(done)
                save(done, wall_before + time.perf_counter() - t0)
    except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGHUP (cernet_cli.signals)
        interrupted = True
    wall = wall_before + time.perf_counter() - t0
    res = rule.result(done, wall, interrupted, start if resume else None)
    # a signal cannot cut the last save short; once the run was stopped, a second one cannot cut
    # short what the command reports after it either: it is held for the exit code (signals.pending)
    with deferred(raise_after=not interrupted):
        rule.write(done, final=True)
        if interrupted and diverged is None:
            save(done, wall)  # Ctrl-C loses nothing: --resume goes on from here
        else:
            clear_state(out)
        if out is not None:
            from cernet_cli.files import write_json

            summary = {**res.summary(), "data": identity, "config": config}  # what JSON cannot hold (a Dataset): null
            write_json(out / RUN_JSON, summary, indent=2, unknown=lambda v: None, own=True)
    if diverged is not None:
        raise rule.diverged(diverged)
    return res
