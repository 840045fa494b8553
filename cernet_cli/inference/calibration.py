"""The calibration of recognition by synthesis, stored beside the checkpoint
(``<seed>.recognition.json``): the per-demonstration class vectors (inference/hypotheses.py) and
the temperature curve (inference/temperature.py), fitted on the model's training data by the NLL
of the true class (``calibrate``, ``CalibrationFit``) on every training take of a class with
others, scored without its own hypothesis, and on augmented copies of a class's only take.  The
cost's velocity weight is fitted with it, by the same NLL on the same takes, from
``VELOCITY_WEIGHTS`` (unless given).  Where the training file holds takes of several sittings (the
take records' ``sitting``: ``cernet record`` starts a new one each time it resumes a file), a
calibration take is scored against the other sittings' takes only (``leave_sitting_out``): a new
take comes from a new sitting; with one sitting, the rule above.  ``find_calibration``: the stored
one when it was fitted with the settings asked for, else fitted now.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cernet_cli.inference.config import OUT_OF_STEP_HINT, VELOCITY_WEIGHTS, InferConfig
from cernet_cli.inference.costs import batch_costs, refine_settings
from cernet_cli.inference.hypotheses import Hypotheses, fit_demo_C
from cernet_cli.inference.temperature import (
    TEMPERATURE_GRID,
    TEMPERATURE_KINDS,
    TemperatureCurve,
    curve_nll,
    fit_temperature_curve,
)
from cernet_cli.metrics.dtw import takes_out_of_step

CALIBRATION_FORMAT = "cernet-recognition/2"  # /2: the temperature is a curve over the observed steps
OLD_CALIBRATION_FORMATS = ("cernet-recognition/1",)  # one temperature: read as a flat curve (refitted when the data is found)
CALIBRATION_RULE = "leave-own-demo-out"  # how the temperature is fitted (a stored one of another rule is refitted)
ONE_SITTING, OTHER_SITTINGS = "one sitting", "leave one sitting out"  # fitted_with["sitting_rule"]


@dataclass
class Calibration:
    """What recognition by synthesis learns from the training data, stored beside the checkpoint.

    ``temperature`` is the curve's value at the training length (100 % observed): what a reader
    of one number gets; ``curve`` (None: that one number at every step) is what recognition uses."""

    temperature: float
    demo_C: np.ndarray | None = None  # (J, K) one class vector per training demonstration
    demo_labels: list[str] | None = None
    fitted_with: dict = field(default_factory=dict)  # the settings and data it was fitted with
    curve: TemperatureCurve | None = None
    steps: int | None = None  # the training demonstrations' length (the curve's 100 %)
    velocity_weight: float | None = None  # the cost's velocity weight it was fitted at (None: 5, as before it was fitted)

    def __post_init__(self):
        if not (math.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"calibration temperature must be a finite number > 0, got {self.temperature}")

    @property
    def temperature_curve(self) -> TemperatureCurve:
        return self.curve if self.curve is not None else TemperatureCurve.flat(self.temperature)

    def to_json(self) -> dict:
        return {
            "format": CALIBRATION_FORMAT,
            "temperature": self.temperature,
            "temperature_curve": self.temperature_curve.to_json(self.steps),
            "steps": self.steps,
            "velocity_weight": self.velocity_weight,
            "demo_C": None if self.demo_C is None else np.asarray(self.demo_C).round(7).tolist(),
            "demo_labels": self.demo_labels,
            "fitted_with": self.fitted_with,
        }

    @classmethod
    def from_json(cls, d: dict) -> "Calibration":
        """Also an older file (``OLD_CALIBRATION_FORMATS``: one temperature), as a flat curve;
        its ``fitted_with`` lacks the curve's fit, so ``find_calibration`` refits it when it
        finds the training data (the per-demo class vectors reused) and uses it flat if not."""
        if d.get("format") != CALIBRATION_FORMAT and d.get("format") not in OLD_CALIBRATION_FORMATS:
            raise ValueError(f"not a recognition calibration (format {d.get('format')!r})")
        C = d.get("demo_C")
        curve = d.get("temperature_curve") if d.get("format") == CALIBRATION_FORMAT else None
        w = d.get("velocity_weight", (d.get("fitted_with") or {}).get("velocity_weight"))
        return cls(
            float(d["temperature"]),
            None if C is None else np.asarray(C, dtype=np.float64),
            d.get("demo_labels"),
            dict(d.get("fitted_with") or {}),
            None if curve is None else TemperatureCurve.from_json(curve),
            None if d.get("steps") is None else int(d["steps"]),
            None if w is None else float(w),
        )


def calibration_path(mem) -> Path | None:
    from cernet_cli.run_layout import recognition_file

    p = mem.meta.get("path")
    return None if p is None else recognition_file(p)


def load_calibration(mem) -> Calibration | None:
    p = calibration_path(mem)
    if p is None or not p.is_file():
        return None
    from cernet_cli.readers import read_json

    try:
        return Calibration.from_json(read_json(p, "calibration"))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def save_calibration(mem, cal: Calibration) -> Path:
    p = calibration_path(mem)
    if p is None:
        raise ValueError("the model was not loaded from a checkpoint file: nowhere to store its calibration")
    from cernet_cli.files import write_json

    write_json(p, cal.to_json(), indent=1, own=True)  # a temp file renamed over p: never opens a FIFO there
    return p


def _settings(cfg: InferConfig) -> dict:
    """The scoring settings a calibration depends on (the translation prior only under the grid cost)."""
    return {
        "velocity_weight": cfg.velocity_weight,
        "time_scales": list(cfg.time_scales),
        "time_shifts": list(cfg.time_shifts),
        "offset_prior": cfg.offset_prior if cfg.cost == "grid" else None,
        "cost": cfg.cost,
        "band": cfg.band,
        "end_window": cfg.end_window,
        "refine": refine_settings(cfg),
    }


_SETTINGS_ADDED = {"end_window": 0.0}  # what a calibration stored before a setting existed was fitted at


def _same_settings(cal: Calibration, cfg: InferConfig) -> bool:
    """The stored calibration was fitted with ``cfg``'s scoring settings; a weight asked to be
    fitted (None) is also met by one fitted at a fixed weight (before the weight was fitted)."""
    got = {**_SETTINGS_ADDED, **cal.fitted_with}
    return all(
        got.get(k) == v or (k == "velocity_weight" and v is None and got.get(k) is not None) for k, v in _settings(cfg).items()
    )


def _own_hypothesis(hyp: Hypotheses, cls: np.ndarray, demos: bool) -> np.ndarray:
    """(B, J) bool: each training demonstration's own fitted hypothesis, where its class has
    other demonstrations (a copy of a demo is then scored as a new take would be: without the
    hypothesis fitted to that very demo, which would make the fitted temperature overconfident)."""
    B, J = len(cls), len(hyp.C)
    out = np.zeros((B, J), dtype=bool)
    if demos and hyp.kind in ("demos", "both"):
        first = J - B  # the per-demo hypotheses come last, in order
        counts = np.bincount(cls)
        for i in range(B):
            out[i, first + i] = counts[cls[i]] > 1
    return out


def leave_sitting_out(hyp: Hypotheses, cls: np.ndarray, sittings, own: np.ndarray) -> np.ndarray:
    """``own`` (B, J) with, for each training take whose class has takes in another sitting, every
    per-take hypothesis of its own sitting left out too, of each class that has takes in another
    sitting (so every class keeps a hypothesis): the take is scored against the other sittings'
    takes only.  ``sittings`` (B,) ints, or None; with one sitting ``own`` is returned as it is."""
    s = None if sittings is None else np.asarray(sittings)
    B, J = len(cls), len(hyp.C)
    if s is None or len(np.unique(s)) < 2 or hyp.kind not in ("demos", "both"):
        return own
    if len(s) != B:
        raise ValueError(f"{len(s)} sittings for {B} training takes")
    out, first = own.copy(), J - B  # the per-take hypotheses come last, in order
    for i in range(B):
        same = s == s[i]
        elsewhere = np.isin(cls, np.unique(cls[~same]))  # takes of a class recorded in another sitting too
        if elsewhere[i]:
            out[i, first:] |= same & elsewhere
    return out


def sitting_rule(sittings, kind: str) -> str:
    """``OTHER_SITTINGS`` where the takes come from more than one sitting and hypotheses of ``kind``
    include the per-take ones (``leave_sitting_out`` has some to leave out), else ``ONE_SITTING``."""
    several = sittings is not None and len(np.unique(np.asarray(sittings))) > 1
    return OTHER_SITTINGS if several and kind in ("demos", "both") else ONE_SITTING


@dataclass(frozen=True)
class CalibrationFit:
    """How ``calibrate`` fits the temperature: on the training takes (``takes``: a take of a class
    with other takes as it is, scored without its own hypothesis; ``copies`` augmented copies of a
    class's only take, ``cernet_cli.data.augment`` at ``level``, seeded by ``seed``), a curve of
    ``kind`` (``TEMPERATURE_KINDS``) over ``fractions`` of the training length observed."""

    level: str | float = "human"
    copies: int = 30  # per lone take: 3 left the fitted temperature at the draw's mercy (PbDlib
    # 1-shot ECE at 50 % 0.052 / 0.037 for augmentation seeds 0 / 1); 30: 0.041 (built-in, the sim
    # person: 0.070 -> 0.055), both within what calibrated confidences score on those queries; ~13 s
    # for 26 letters, once per model (docs/inference.md "Seeds, and what an ECE of 0.05 can tell")
    seed: int = 0
    kind: str = "power"  # measured best with "lone" (bench/temperature_curve.py): "grid" fits each
    # fraction alone, and where every calibration take is right by a margin its temperature collapses
    # to the bound (p = 1 for all: ties, AUROC 0.98 -> 0.58 at 50 % on PbDlib 3-shot)
    fractions: tuple = TEMPERATURE_GRID
    takes: str = "lone"  # augmented: "lone" only the takes that are their class's only one (a take
    # of a class with others, scored without its own hypothesis, is already a new take to them:
    # it is scored once, as it is); "all" every take (augmenting those too makes the calibration
    # takes farther from the stored ones than a new take is: under-confident)

    def __post_init__(self):
        if self.kind not in TEMPERATURE_KINDS:
            raise ValueError(f"temperature curve kind must be one of {TEMPERATURE_KINDS}, got {self.kind!r}")
        if self.takes not in ("lone", "all"):
            raise ValueError(f"takes must be 'lone' or 'all', got {self.takes!r}")
        if int(self.copies) < 1 or not self.fractions or not all(0 < f <= 1 for f in self.fractions):
            raise ValueError(f"copies must be >= 1 and fractions in (0, 1], got {self.copies}, {self.fractions}")
        object.__setattr__(self, "fractions", tuple(sorted(float(f) for f in self.fractions)))

    def steps(self, T: int) -> list[int]:
        """The observed steps n the curve is fitted at, for demonstrations of T steps."""
        return sorted({max(1, int(round(f * T))) for f in self.fractions})

    def temperature_fit(self) -> dict:
        """What ``fitted_with["temperature_fit"]`` records (a stored calibration of another is refitted)."""
        return {"kind": self.kind, "fractions": list(self.fractions), "augmented": self.takes, "copies": int(self.copies)}

    def takes_and_truth(self, x: np.ndarray, cls: np.ndarray, own: np.ndarray):
        """The calibration takes (N, T, D) metres, the hypotheses each leaves out (N, J) and
        their classes (N,), from the demonstrations x (B, T, D), cls (B,) and ``own`` (B, J)."""
        from cernet_cli.data.augment import augment

        aug = augment(x, self.level, self.copies, self.seed)  # copy-major
        out, excl, truth = aug, np.tile(own, (self.copies, 1)), np.tile(cls, self.copies)
        if self.takes == "lone":
            scored_alone = own.any(axis=1)  # its class has other takes: itself, once
            lone = np.tile(~scored_alone, self.copies)
            out = np.concatenate([x[scored_alone], out[lone]])
            excl = np.concatenate([own[scored_alone], excl[lone]])
            truth = np.concatenate([cls[scored_alone], truth[lone]])
        return out, excl, truth


def calibration_costs(
    mem, cfg: InferConfig, cal: Calibration, x: np.ndarray, cls: np.ndarray, fit: CalibrationFit, progress=None, sittings=None
):
    """The hypotheses of ``cal`` and the class costs (N, T, K) of the calibration takes ``fit``
    draws from the demonstrations x (B, T, D) metres of classes ``cls`` (each scored without its
    own hypothesis where its class has others; with ``sittings`` (B,) of more than one, without
    its own sitting's, ``leave_sitting_out``), with their classes (N,): what the temperature is
    fitted on (``progress(t)`` after each of the T steps)."""
    hyp = Hypotheses.build(mem, cfg, cal, x.shape[1])
    own = leave_sitting_out(hyp, cls, sittings, _own_hypothesis(hyp, cls, cal.demo_C is not None))
    takes, leave_out, truth = fit.takes_and_truth(x, cls, own)
    return hyp, batch_costs(hyp, mem.scaler.to_norm(takes), leave_out, progress), truth


def calibrate(
    mem,
    trajectories_m: np.ndarray,
    labels,
    cfg: InferConfig | None = None,
    demos: bool | None = None,
    fit: CalibrationFit | None = None,
    iters: int = 300,
    demo_C: np.ndarray | None = None,
) -> Calibration:
    """Fit what synthesis needs from the training demonstrations (B, T, 3) metres.

    ``demos`` (default: when some class has several demonstrations): fit one class vector per
    demonstration.  The temperature curve is fitted as ``fit`` says (default ``CalibrationFit()``),
    scored with the hypotheses the recogniser will use, less each demonstration's own fitted
    hypothesis where its class has others (``_own_hypothesis``).  ``cfg.velocity_weight`` None: the
    cost's velocity weight too, the one of ``VELOCITY_WEIGHTS`` whose fitted curve has the lowest
    NLL on those takes.  ``demo_C`` given (fitted before on the same demonstrations): reused, only
    the temperature (and weight) is fitted.  Its progress goes to ``logging`` (``Calibrator`` with
    a ``progress.Reporter`` shows it on a console)."""
    return Calibrator(mem, cfg or InferConfig(), fit or CalibrationFit(), iters).run(trajectories_m, labels, demos, demo_C)


@dataclass
class Calibrator:
    """``calibrate``'s work, each long part with its progress on ``reporter`` (a
    ``cernet_cli.progress.Reporter``; None: the default one, plain lines into ``logging``): the
    per-take class vectors (``iters`` Adam steps, when fitted), then the temperature curve, one
    pass over the calibration takes' steps per velocity weight tried."""

    mem: object
    cfg: InferConfig
    fit: CalibrationFit
    iters: int = 300
    reporter: object = None

    def run(
        self, trajectories_m, labels, demos: bool | None = None, demo_C: np.ndarray | None = None, sittings=None
    ) -> Calibration:
        """``sittings`` (one int per take, or None: one sitting): the sitting each take was recorded
        in; with more than one, each take is scored against the other sittings' (``leave_sitting_out``)."""
        from dataclasses import replace

        from cernet_cli.progress import Reporter

        mem, cfg, fit, iters = self.mem, self.cfg, self.fit, int(self.iters)
        rep = self.reporter if self.reporter is not None else Reporter()
        x = np.asarray(trajectories_m, dtype=np.float64)
        labels = list(labels)
        cls = np.array(mem.class_ids(labels))
        if demos is None:
            demos = len(set(labels)) < len(labels)
        if demos and (demo_C is None or len(demo_C) != len(x)):
            with rep.steps(f"calibration: fitting a class vector to each of {len(x)} takes", iters) as bar:
                demo_C = fit_demo_C(mem, mem.scaler.to_norm(x), cls, iters, progress=bar.update)
        elif not demos:
            demo_C = None
        T = x.shape[1]
        cal = Calibration(1.0, demo_C, labels if demos else None, steps=T)
        steps = fit.steps(T)
        nll: dict[float, float] = {}
        weights = VELOCITY_WEIGHTS if cfg.velocity_weight is None else (cfg.velocity_weight,)
        label = f"calibration: fitting the confidence on {len(x)} takes" + (
            f" x {len(weights)} velocity weights" if len(weights) > 1 else ""
        )
        with rep.steps(label, len(weights) * T) as bar:
            for i, w in enumerate(weights):

                def tick(t, i=i, w=w):
                    bar.update(i * T + t, info=f"velocity weight {w:g}")

                hyp_w, costs, truth = calibration_costs(mem, replace(cfg, velocity_weight=w), cal, x, cls, fit, tick, sittings)
                at = costs[:, [n - 1 for n in steps]]
                curve = fit_temperature_curve(at, truth, steps, fit.kind)
                nll[w] = curve_nll(at, truth, steps, curve)
                if nll[w] == min(nll.values()):
                    hyp, cal.curve, cal.velocity_weight = hyp_w, curve, float(w)
        cal.temperature = cal.curve.at(T)
        cal.fitted_with = {
            **_settings(cfg),
            "velocity_weight_nll": {f"{w:g}": round(v, 5) for w, v in nll.items()},
            "rule": CALIBRATION_RULE,
            "sitting_rule": sitting_rule(sittings, hyp.kind),
            "sittings": 1 if sittings is None else len(np.unique(np.asarray(sittings))),
            "hypotheses": hyp.kind,
            "demonstrations": len(x),
            "augment": {"level": fit.level, "copies": int(fit.copies), "seed": int(fit.seed), "takes": fit.takes},
            "temperature_fit": fit.temperature_fit(),
            "demo_C_iters": iters if demos else 0,
        }
        return cal


def calibration_for(mem, cfg: InferConfig, training=None, save: bool = True, log=None) -> Calibration | None:
    """``find_calibration``'s calibration (None: uncalibrated, temperature 1 is then used)."""
    return find_calibration(mem, cfg, training, save, log)[0]


def find_calibration(
    mem, cfg: InferConfig, training=None, save: bool = True, log=None, reporter=None
) -> tuple[Calibration | None, str | None]:
    """(calibration, None), or (None, why recognition is uncalibrated).

    The stored calibration when it was fitted with these settings; else fitted now on
    ``training`` (a Dataset holding exactly the model's classes, else a DatasetError), by default
    the model's own training data as ``data.provenance.resolve`` finds it (by path and content
    hash, never by the metadata's source text), and stored beside the checkpoint.  A stored one
    fitted with these settings but an older temperature fit (a flat temperature, format /1) is
    refitted when the data is found, else used as it is (flat).  A fit shows its progress on
    ``reporter`` (a ``progress.Reporter``; None: plain lines into ``logging``), after one ``log``
    line saying what it fits and why."""
    from cernet_cli.data.dataset import content_hash
    from cernet_cli.data.provenance import check_classes, resolve, take_sittings

    if training is not None:
        check_classes(mem, training)
    cal = load_calibration(mem)
    stale = None  # fitted with these settings, by an older temperature fit (or at a fixed weight)
    if cal is not None and cal.fitted_with.get("rule") == CALIBRATION_RULE and _same_settings(cal, cfg):
        if cal.fitted_with.get("temperature_fit") == CalibrationFit().temperature_fit() and (
            cal.fitted_with.get("velocity_weight") == cfg.velocity_weight
        ):
            return cal, None
        stale = cal
    if training is None:
        found = resolve(mem)
        if found.dataset is None and stale is not None:
            return stale, None
        if found.dataset is None:
            why = found.reason if cal is None else f"the stored calibration was fitted with other settings, and {found.reason}"
            return None, why
        training, where = found.dataset, found.where
    else:
        where = str(training.path) if training.path is not None else str(training.metadata.get("source"))
    keep = [i for i, l in enumerate(training.labels) if l in mem.classes]
    t0 = time.perf_counter()
    labels = [training.labels[i] for i in keep]
    sittings = take_sittings(training, where)[keep]
    rule = f"{OTHER_SITTINGS} of {len(set(sittings.tolist()))}" if len(set(sittings.tolist())) > 1 else ONE_SITTING
    reuse = learnt = mem.take_codes(labels)  # the per-take class vectors learnt in training, when it learnt them
    if reuse is None and cal is not None and cal.demo_C is not None and cal.demo_labels == labels:
        reuse = cal.demo_C  # the per-demo class vectors do not depend on the scoring settings
    if log is not None:
        log(
            f"calibrating recognition on the {len(keep)} training takes ({where}; {rule}): "
            + ("the stored calibration was fitted with other settings" if cal is not None else "once per model")
            + f", stored beside the checkpoint{'' if save else ' (not saved)'}"
        )
    from cernet_cli.progress import Reporter

    rep = reporter if reporter is not None else Reporter()
    cal = Calibrator(mem, cfg, CalibrationFit(), reporter=rep).run(
        training.trajectories[keep], labels, demo_C=reuse, sittings=sittings
    )
    if learnt is not None:
        cal.fitted_with["demo_C_iters"] = "learnt in training (take codes)"
    cal.fitted_with["data"] = {"where": where, "sha256": content_hash(training)}
    with rep.busy("calibration: how far out of step the takes of a class are"):
        cal.fitted_with["takes_out_of_step"] = takes_out_of_step(training.trajectories[keep], labels)
    if save and calibration_path(mem) is not None:
        p = save_calibration(mem, cal)
        if log is not None:
            log(
                f"calibrated recognition on {len(keep)} training demonstrations in {time.perf_counter() - t0:.0f} s "
                f"(temperature {cal.temperature_curve.describe(cal.steps)}; {describe_sittings(cal)}) -> {p}"
            )
    hint = end_window_hint(cal, cfg)
    if hint and log is not None:
        log(hint)
    return cal, None


def describe_sittings(cal: Calibration) -> str:
    """How the calibration takes were scored, for a line: "one sitting" or "leave one sitting out
    of 3" (a calibration stored before sittings: one sitting)."""
    rule = cal.fitted_with.get("sitting_rule", ONE_SITTING)
    return f"{rule} of {cal.fitted_with.get('sittings')}" if rule == OTHER_SITTINGS else str(rule)


def end_window_hint(cal: Calibration, cfg: InferConfig) -> str | None:
    """One line suggesting ``--end-window`` when the training takes are out of step as the
    simulated person's are (``OUT_OF_STEP_HINT``) and no window is set; else None."""
    t = cal.fitted_with.get("takes_out_of_step")
    if not t or cfg.end_window or cfg.cost != "dtw" or t["median_of_n"] < OUT_OF_STEP_HINT:
        return None
    return (
        f"the training takes of a class are out of step by a median {t['median']:.0f} steps at "
        f"{t['fraction']:.0%} of a take ({t['median_of_n']:.2f} of the steps observed): --end-window "
        f"{round(t['median_of_n'], 2):g} may recognise such takes better (docs/inference.md, 'Where the prefix ends')"
    )
