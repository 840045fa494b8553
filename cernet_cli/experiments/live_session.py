"""A live recognition session (``cernet infer --live``, and every backend without a simulated
person): a person moves the compliant arm, or the simulator's demonstrator draws a letter, and the
recogniser (inference/live.py) names the class at every control step.

``live_session`` connects the backend, runs the trial, decides (with ``commit_at`` P) the class at
the first step whose top probability reached P, and writes the steps to ``out/live.npz``; the CLI
only parses its options, shows the steps (``on_step``) and prints the summary:

    rec = live_session(mem, make_backend("sim"), LiveSession(InferConfig(), letter="a", out=Path("out")))
    rec.summary["top1"], rec.summary.get("commit")
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from cernet_cli.inference.config import InferConfig, StepResult


@dataclass(frozen=True)
class LiveSession:
    """What a live session is told: the recogniser's settings (``cfg``, ``calibration``: synthesis's,
    None: the stored one, fitted now if missing), the letter a simulated person draws (``letter``,
    None: the model's first class) and from which trajectories (``person_draws``: 'auto' the model's
    training data, 'builtin', or a dataset path), the early decision ``commit_at`` P, the folder for
    live.npz (``out``, None: none written) and the hooks: ``on_letter(letter, path)`` once before the
    first step (``"live"`` and None for a real person), ``on_step(t, StepResult)`` after every step."""

    cfg: InferConfig = field(default_factory=InferConfig)
    calibration: object = None
    letter: str | None = None
    person_draws: str | Path = "auto"
    commit_at: float | None = None
    out: Path | None = None
    on_letter: Callable[[str, np.ndarray | None], None] | None = None
    on_step: Callable[[int, StepResult], None] | None = None


@dataclass
class LiveRecognition:
    """What a live session observed: the tip positions (steps, 3) metres, the per-step results, the
    letter the simulated person drew (None: a real person), the summary (what ``--json`` writes:
    Top-1/2/3, latency, the settings, ``commit`` with ``commit_at``) and live.npz's path when written."""

    observed: np.ndarray
    results: list[StepResult]
    letter: str | None
    summary: dict
    wrote: Path | None = None


def person_path(mem, backend, settings: LiveSession) -> tuple[str | None, np.ndarray | None]:
    """(the letter, its trajectory (T, 3) metres) the backend's simulated person draws; (None, None)
    for a backend without one (a real person moves the arm)."""
    if not backend.features.can_demonstrate:
        return None, None
    from cernet_cli.data.truth import truth_array
    from cernet_cli.experiments.recognise import person_draws

    letter = settings.letter or mem.classes[0]
    return letter, truth_array(person_draws(mem, settings.person_draws), [letter], mem.steps)[0]


def live_session(mem, backend, settings: LiveSession) -> LiveRecognition:
    """One live trial on ``backend`` (connected here and always closed; Ctrl-C ends the trial with
    the steps done so far): the summary of its steps and, with ``settings.out``, live.npz there.
    No step observed: an empty summary, nothing written."""
    from cernet_cli.inference.live import recognise_live
    from cernet_cli.robot.loop import session

    letter, path = person_path(mem, backend, settings)  # before the arm is connected: a data error moves nothing
    with session(backend):
        if settings.on_letter is not None:
            settings.on_letter(letter or "live", path)
        obs, results = recognise_live(
            mem, backend, settings.cfg, person_draws=path, calibration=settings.calibration, on_step=settings.on_step
        )
    if not results:
        return LiveRecognition(obs, results, letter, {})
    rec = LiveRecognition(obs, results, letter, summarise(backend.name, settings, results))
    if settings.out is not None:
        rec.wrote = write_steps(mem, settings.out, obs, results)
    return rec


def summarise(backend: str, settings: LiveSession, results: list[StepResult]) -> dict:
    """The live trial's summary: the last step's ranking, the per-step latency, the settings, for
    synthesis the weight and temperature the cost used, and with ``commit_at`` P the decision."""
    from cernet_cli.metrics.calibration import latency_ms

    cfg, calibration, last = settings.cfg, settings.calibration, results[-1]
    summary = {
        "backend": backend,
        "steps": len(results),
        "top1": last.top1,
        "top2": last.top2,
        "mse": last.mse,
        "top3": last.labels[:3],
        "C": last.C.tolist(),
        **latency_ms(np.array([r.step_ms for r in results])),
        "config": cfg.to_dict(),
        "method": cfg.method,
    }
    if cfg.method == "synthesis":
        from cernet_cli.inference.config import scoring_config
        from cernet_cli.inference.temperature import temperature_curve, temperature_report

        summary["calibrated"] = calibration is not None and cfg.temperature is None
        summary["velocity_weight"] = scoring_config(cfg, calibration).velocity_weight  # the one the cost used
        summary["temperature"], summary["temperature_curve"] = temperature_report(
            temperature_curve(cfg, calibration), calibration
        )
    if settings.commit_at is not None:
        summary["commit"] = commit(results, settings.commit_at)
    return summary


def commit(results: list[StepResult], threshold: float) -> dict:
    """The early decision: the first step whose top probability reached ``threshold`` (else the
    last step's top class, ``reached`` False)."""
    from cernet_cli.metrics.calibration import commit_steps

    (i,), (hit,) = commit_steps([r.scores[0] for r in results], threshold)
    return {
        "threshold": threshold,
        "step": int(i) + 1,
        "earliness": (int(i) + 1) / len(results),
        "label": results[i].top1,
        "p": float(results[i].scores[0]),
        "reached": bool(hit),
    }


def write_steps(mem, out: Path, obs: np.ndarray, results: list[StepResult]) -> Path:
    """``out/live.npz`` (atomic: never half a file): the observed tip, the class vector (p for
    synthesis) and the error at every step, the step times and the classes."""
    from cernet_cli.files import write_npz

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arrays = dict(
        observed=obs,
        C_history=np.stack([r.C for r in results]),
        mse_history=np.array([r.mse for r in results]),
        step_ms=np.array([r.step_ms for r in results]),
        classes=np.array(mem.classes, dtype=str),
    )
    path = out / "live.npz"
    write_npz(path, arrays, own=True)
    return path
