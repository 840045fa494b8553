"""The recognition experiment (paper Sec. 4.4): trials of known letters recognised (by synthesis,
the default, or the paper's past reconstruction), scored, beside the DTW nearest-neighbour peer
(prefix and open-end, nearest over every training demonstration) on the same trials.

``cernet infer --letter-trials N`` / ``--from FILE`` and the demo's recognition stage both run it:

    trials = simulated_trials(mem, ref, labels, backend=make_backend("sim"), variation="human", seed=0)
    rec = recognise(mem, trials, InferConfig(), Scoring(truth=ref))
    rec.summary()["top1"], rec.save("out/")
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from cernet_cli.data.dataset import Dataset
from cernet_cli.data.truth import truth_array, truth_for
from cernet_cli.experiments.record import check_options
from cernet_cli.inference.config import InferConfig, InferResult
from cernet_cli.readers import settings


@dataclass
class Trials:
    """What the recogniser observes: (B, T, 3) tip positions in metres, with their true labels."""

    observed: np.ndarray
    labels: list[str]
    source: str


@dataclass
class Recognition:
    trials: Trials
    result: InferResult
    classes: list[str]
    stats: dict | None = None  # accuracy, confidence statistics (labels known to the model)
    dtw_nn: list[dict] | None = None  # the DTW nearest-neighbour peer, Top-1 by fraction observed
    dtw_nn_open_end: list[dict] | None = None
    figures: list[Path] = field(default_factory=list)
    calibrated: bool | None = None  # synthesis: p(class) from a fitted calibration (None: past reconstruction)
    uncalibrated_reason: str | None = None

    @property
    def top1(self) -> list[str]:
        return [self.classes[i] for i in self.result.top1]

    @property
    def top2(self) -> list[str]:
        return [self.classes[i] for i in self.result.top2]

    @property
    def truth(self) -> np.ndarray | None:
        if self.stats is None:
            return None
        return np.array([self.classes.index(l) for l in self.trials.labels])

    def summary(self) -> dict:
        r = self.result
        s = {
            "source": self.trials.source,
            "trials": len(self.trials.labels),
            "wall_s": round(r.wall_s, 3),
            "ms_per_step_batch": float(np.mean(r.step_ms)),
            "network_steps_evaluated": int(r.window_steps),
        }
        if self.stats is not None:
            s.update(self.stats)
        if self.dtw_nn is not None:
            s["dtw_nn"] = self.dtw_nn
        if self.dtw_nn_open_end is not None:
            s["dtw_nn_open_end"] = self.dtw_nn_open_end
        s["method"] = r.config.method
        if self.calibrated is not None:
            s["calibrated"] = self.calibrated
            if not self.calibrated:
                s["uncalibrated_reason"] = self.uncalibrated_reason
        if r.temperature is not None:
            s["temperature"] = r.temperature  # at 100 % observed (the curve's value there)
        if r.temperature_curve is not None:
            s["temperature_curve"] = r.temperature_curve
        if r.hypotheses is not None:
            s["hypotheses"] = r.hypotheses
        if self.figures:
            s["figures"] = [str(p) for p in self.figures]
        s["per_trial"] = [
            {"label": l, "top1": a, "top2": b, "mse": float(m)}
            for l, a, b, m in zip(self.trials.labels, self.top1, self.top2, r.mse)
        ]
        return s

    def save(self, out: str | Path, figures: bool = True) -> Path:
        """trials.npz (atomic: never half a file; and the figures, when the labels are the model's
        classes) in ``out``."""
        from cernet_cli.files import write_npz
        from cernet_cli.report.recognition_figures import write_figures

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        r = self.result
        arrays = dict(
            labels=np.array(self.trials.labels, dtype=str),
            C=r.C,
            C_history=r.C_history,
            top1=np.array(self.top1, dtype=str),
            top2=np.array(self.top2, dtype=str),
            mse=r.mse,
            mse_history=r.mse_history,
            observed=self.trials.observed.astype(np.float32),
            classes=np.array(self.classes, dtype=str),
        )
        write_npz(out / "trials.npz", arrays)
        if figures and self.stats is not None:
            peer = {x["fraction"]: x["top1"] for x in self.dtw_nn} if self.dtw_nn else None
            self.figures = write_figures(out, r.C_history, r.mse, self.truth, self.classes, self.stats, peer, r.config.method)
        return out / "trials.npz"


PERSON_DRAWS_HINT = "pass --person-draws PATH (the training data) or --person-draws builtin"


def person_draws(mem, source: str | Path | Dataset = "auto") -> Dataset:
    """The trajectories the simulated person draws, one per class: ``source`` 'auto' (the model's
    training data, found by its stored path and hash: data.provenance), 'builtin' or a dataset."""
    if str(source) == "auto":
        from cernet_cli.data.provenance import training_data

        source = training_data(mem, PERSON_DRAWS_HINT)
    return truth_for(mem, source)


def simulated_trials(mem, person_draws: Dataset, labels: list[str], backend, variation="human", seed: int | None = 0) -> Trials:
    """The backend's built-in demonstrator (a simulated person) draws each label's path in ``person_draws``."""
    R = truth_array(person_draws, labels, mem.steps)
    observed = backend.simulate_demonstrations(R, variation, seed=seed)
    return Trials(np.asarray(observed, dtype=np.float64), list(labels), f"{backend.name} demonstrator, variation {variation}")


MAX_TRIAL_FACTOR = 10  # a trial may be this many times longer than the model's letters


def recorded_trials(ds: Dataset, source: str) -> Trials:
    return Trials(ds.trajectories.astype(np.float64), list(ds.labels), source)


@dataclass(frozen=True)
class Scoring:
    """What ``recognise`` scores beside the recogniser: the DTW nearest-neighbour peer (``dtw``)
    against ``templates`` (default: every training take of the model, else ``truth``), and with
    ``commit_at`` P (0 < P <= 1) the early decisions.  Checked once when built (a ValueError names
    the field)."""

    truth: Dataset | None = None
    dtw: bool = True
    templates: Dataset | None = None
    commit_at: float | None = None

    def __post_init__(self) -> None:
        check_options(self, {"dtw": "bool"}, ValueError)
        if self.commit_at is not None and (isinstance(self.commit_at, bool) or not 0 < self.commit_at <= 1):
            raise ValueError(f"Scoring: commit_at must be in (0, 1] or None, got {self.commit_at!r}")
        for name in ("truth", "templates"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), Dataset):
                raise ValueError(f"Scoring: {name} must be a Dataset or None, got {type(getattr(self, name)).__name__}")


def recognise(
    mem,
    trials: Trials,
    cfg: InferConfig | None = None,
    scoring: Scoring | None = None,
    progress: Callable[[int, int], None] | None = None,
    calibration=None,
    log=None,
    reporter=None,
) -> Recognition:
    """Recognise every trial (batched), score it when its labels are the model's classes, and run
    the DTW nearest-neighbour peer on the same trials, as ``scoring`` (a ``Scoring``; None: its
    defaults) says.

    Synthesis uses ``calibration`` (default: the one stored beside the checkpoint, fitted on the
    training data now if missing; ``rec.calibrated`` says whether one was used, and if not,
    ``rec.uncalibrated_reason`` why).  The stats then also hold the calibration of p(class | prefix)
    at 25/50/75/100 % (``calibration``) and, with ``commit_at`` P, the early decisions (``early``).

    ``reporter`` (a ``cernet_cli.progress.Reporter``): the calibration, the recognition (unless
    ``progress`` is given) and the DTW peer show their progress there."""
    from contextlib import nullcontext

    from cernet_cli.baselines.dtw_nn import evaluate as dtw_nn
    from cernet_cli.baselines.dtw_nn import training_templates
    from cernet_cli.inference.calibration import find_calibration
    from cernet_cli.inference.recognisers import recognise_batch
    from cernet_cli.metrics.calibration import by_fraction, early_decisions
    from cernet_cli.metrics.recognition import summarise

    sc = settings(scoring, Scoring, "recognise(): scoring")
    cfg = cfg or InferConfig()
    T = trials.observed.shape[1]
    if T > MAX_TRIAL_FACTOR * mem.steps:  # recognising (and DTW, quadratic in T) would run for hours
        raise ValueError(
            f"{trials.source}: trials of {T:,} steps; the model's letters are {mem.steps} steps and "
            f"cernet recognises trials of at most {MAX_TRIAL_FACTOR} x that ({MAX_TRIAL_FACTOR * mem.steps:,}); "
            "resample or cut them"
        )
    why = None
    if cfg.method == "synthesis" and calibration is None:
        calibration, why = find_calibration(mem, cfg, log=log, reporter=reporter)
    if progress is None and reporter is not None:
        with reporter.steps(f"recognising {len(trials.labels)} trials", T, transient=True) as bar:
            res = recognise_batch(mem, trials.observed, cfg, calibration, progress=lambda d, _: bar.update(d))
    else:
        res = recognise_batch(mem, trials.observed, cfg, calibration, progress=progress)
    rec = Recognition(trials, res, list(mem.classes))
    if cfg.method == "synthesis":
        rec.calibrated = calibration is not None and cfg.temperature is None
        rec.uncalibrated_reason = None if rec.calibrated else (why or "the temperature was given (--temperature), not fitted")
    if all(l in mem.classes for l in trials.labels):
        truth = np.array(mem.class_ids(trials.labels))
        rec.stats = summarise(res.C_history, res.mse, truth, mem.classes)
        rec.stats["calibration"] = by_fraction(res.probabilities, truth)
        if sc.commit_at is not None:
            e = early_decisions(res.probabilities, truth, sc.commit_at)
            rec.stats["early"] = {k: v for k, v in e.items() if k not in ("step", "pred")}
        tpl = sc.templates if sc.templates is not None else training_templates(mem, sc.truth)
        if sc.dtw and tpl is not None:
            x, lab = tpl.trajectories.astype(np.float64), list(tpl.labels)
            busy = reporter.busy(f"DTW nearest-neighbour peer on {len(lab)} templates", start=True) if reporter else nullcontext()
            with busy:
                rec.dtw_nn = dtw_nn(trials.observed, np.array(trials.labels), x, lab)
                rec.dtw_nn_open_end = dtw_nn(trials.observed, np.array(trials.labels), x, lab, mode="open_end")
    return rec
