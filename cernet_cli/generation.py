"""Closed-loop generation and perturbation on a backend (paper Sec. 4.2-4.3, SPEC Sec. 4).

Generation, one letter at a time: C is the letter's one-hot vector; every step the model predicts
x_t (its prior), the shared loop bounds it (workspace, max step) and the backend moves towards
it for one control period, then the **measured** tip position is fed back as the observation
(posterior update of the hidden states).  The prediction is never fed back.  ``closed_loop=False``
plays the model back open loop (h_q = h_p) on the same robot, for comparison.

Perturbation (steps 40-45 by default, inclusive): ``push`` physically displaces the arm
(``backend.push``, the simulator's external force), ``offset`` adds the offset to the
observation the model sees, as in the paper.  Metrics against the unperturbed run of the same
model and mode: peak deviation, steps from the end of the disturbance until the trajectory is
back within a tolerance (and stays), DTW after the disturbance.

DTW (``dtw_score``) is the paper's: dtaidistance ``dtw.distance`` per axis in metres between the
generated and the training trajectory, averaged over the axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .backend import Backend, BackendError
from .constants import PERTURB_END, PERTURB_START
from .dataset import Dataset, DatasetError, load_dataset, save_dataset
from .loop import ControlLoop, SafetyLimits


# --- DTW, the paper's convention ------------------------------------------------------------
def dtw_score(generated, reference) -> float:
    """Mean over the 3 axes of dtaidistance ``dtw.distance`` (metres) between two (T, 3) paths."""
    from dtaidistance import dtw
    g = np.ascontiguousarray(generated, dtype=np.double)
    r = np.ascontiguousarray(reference, dtype=np.double)
    if g.ndim != 2 or r.ndim != 2 or g.shape[1] != r.shape[1]:
        raise ValueError(f"dtw_score needs two (T, D) arrays with the same D, got {g.shape} and {r.shape}")
    return float(np.mean([dtw.distance(np.ascontiguousarray(g[:, d]), np.ascontiguousarray(r[:, d]), use_c=True)
                          for d in range(g.shape[1])]))


def dtw_per_axis(generated, reference) -> np.ndarray:
    from dtaidistance import dtw
    g, r = np.asarray(generated, np.double), np.asarray(reference, np.double)
    return np.array([dtw.distance(np.ascontiguousarray(g[:, d]), np.ascontiguousarray(r[:, d]), use_c=True)
                     for d in range(g.shape[1])])


# --- perturbation ---------------------------------------------------------------------------
AXES = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}


def parse_direction(direction) -> np.ndarray:
    """``x``, ``-y``, ``z`` or ``dx,dy,dz`` -> a unit vector."""
    if isinstance(direction, str):
        s = direction.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        key = s.lstrip("+-")
        if key in AXES:
            v = sign * np.array(AXES[key], dtype=float)
        else:
            try:
                v = np.array([float(p) for p in s.split(",")], dtype=float)
            except ValueError:
                raise ValueError(f"direction {direction!r}: use x, -y, z ... or three numbers 'dx,dy,dz'") from None
    else:
        v = np.asarray(direction, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise ValueError(f"direction {direction!r} must be a non-zero 3-vector")
    return v / np.linalg.norm(v)


@dataclass
class Perturbation:
    kind: str = "push"                 # "push" (move the arm) or "offset" (added to the observation)
    size: float = 0.03                 # metres
    direction: np.ndarray | str = "x"
    start: int = PERTURB_START
    end: int = PERTURB_END             # inclusive

    def __post_init__(self):
        if self.kind not in ("push", "offset"):
            raise ValueError(f"perturbation kind must be 'push' or 'offset', not {self.kind!r}")
        if not (np.isfinite(self.size) and self.size >= 0):
            raise ValueError(f"perturbation size must be >= 0 m, got {self.size}")
        if not 0 <= self.start <= self.end:
            raise ValueError(f"perturbation steps must satisfy 0 <= start <= end, got {self.start}..{self.end}")
        self.direction = parse_direction(self.direction)

    @property
    def offset(self) -> np.ndarray:
        return self.size * self.direction

    def active(self, t: int) -> bool:
        return self.start <= t <= self.end

    def to_dict(self) -> dict:
        return {"kind": self.kind, "size": self.size, "direction": self.direction.tolist(),
                "start": self.start, "end": self.end}


# --- one run ------------------------------------------------------------------------------
class GenerationAborted(BackendError):
    """The robot failed mid-run; ``partial`` holds the letters and steps measured before it."""

    def __init__(self, message: str, partial: "Generation"):
        super().__init__(message)
        self.partial = partial


@dataclass
class Generation:
    """What a generation run measured, letter by letter (all metres, (B, T, ...))."""
    labels: list[str]
    observed: np.ndarray               # measured tip positions (what the model was fed, before any offset)
    predictions: np.ndarray            # the model's prior predictions x_t
    commands: np.ndarray               # the bounded targets the backend got
    eps: np.ndarray                    # prediction error (normalised units), zero in open loop
    layer_error: np.ndarray            # |e^n| per layer (B, T, N)
    closed_loop: bool = True
    perturbation: dict | None = None
    clipping: dict = field(default_factory=dict)
    interrupted: bool = False
    steps_done: list[int] = field(default_factory=list)

    def dataset(self, dt: float, metadata: dict | None = None) -> Dataset:
        return Dataset(self.observed, self.labels, dt, dict(metadata or {}))

    def save_steps(self, path: str | Path) -> Path:
        """Per-step predictions, observations, commands and layer errors (.npz, atomic)."""
        from .dataset import atomic_write
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: np.savez(
            tmp, labels=np.array(self.labels, dtype=str), observed=self.observed, predictions=self.predictions,
            commands=self.commands, eps=self.eps, layer_error=self.layer_error,
            steps_done=np.array(self.steps_done), closed_loop=np.bool_(self.closed_loop)), suffix=".npz")
        return path


def generate(mem, backend: Backend, labels, steps: int | None = None, closed_loop: bool = True,
             perturbation: Perturbation | None = None, limits: SafetyLimits | None = None,
             realtime: bool = False, approach_steps: int = 20,
             on_step: Callable[[str, int, dict], None] | None = None) -> Generation:
    """Generate ``labels`` one after the other on a connected ``backend`` with the model ``mem``.

    Before each letter the arm goes home, then towards the model's first prediction for up to
    ``approach_steps`` ticks (bounded moves, the model not stepped), as a robot would.
    Ctrl-C stops cleanly: the letters (and steps) done so far are kept.
    """
    labels = list(labels)
    error = None
    mem.class_ids(labels)                                  # unknown letters: one clear error
    if not backend.features.can_move:
        raise BackendError(f"backend {backend.name!r} cannot follow targets")
    if perturbation is not None and perturbation.kind == "push" and not backend.features.can_push:
        raise BackendError(f"backend {backend.name!r} cannot be pushed; use the 'offset' perturbation")
    T = int(steps or mem.steps)
    B, N = len(labels), mem.config.nodes.__len__()
    g = Generation(labels, np.full((B, T, 3), np.nan), np.full((B, T, 3), np.nan), np.full((B, T, 3), np.nan),
                   np.zeros((B, T, 3)), np.zeros((B, T, N)), closed_loop,
                   perturbation.to_dict() if perturbation else None)
    loop = ControlLoop(backend, limits, realtime=realtime)
    try:
        for b, label in enumerate(labels):
            loop.home()
            if backend.features.can_compliant:
                backend.set_compliant(False)
            stepper = mem.start([label])
            x0 = stepper.predict()[0]
            loop.observe()
            for _ in range(approach_steps):
                if np.linalg.norm(loop.last_obs - x0) < 1e-3:
                    break
                loop.move(x0)
                loop.observe()
            loop.reset_clock()
            done = 0
            for t in range(T):
                x_pred = stepper.predict()[0]
                if perturbation is not None and perturbation.kind == "push" and perturbation.active(t):
                    backend.push(perturbation.offset)
                g.commands[b, t] = loop.move(x_pred)
                obs = loop.observe()
                fed = obs
                if perturbation is not None and perturbation.kind == "offset" and perturbation.active(t):
                    fed = obs + perturbation.offset
                rec = stepper.observe(fed[None] if closed_loop else None)
                g.predictions[b, t], g.observed[b, t] = x_pred, obs
                g.eps[b, t], g.layer_error[b, t] = rec["eps"][0], rec["layer_error"][0]
                done = t + 1
                if on_step is not None:
                    on_step(label, t, {"prediction": x_pred, "observed": obs, "fed": fed, "command": g.commands[b, t],
                                       "eps": rec["eps"][0], "layer_error": rec["layer_error"][0], "stepper": stepper})
            g.steps_done.append(done)
    except (KeyboardInterrupt, BackendError) as e:     # keep what was measured before it
        g.interrupted = True
        error = e
        k = len(g.steps_done)
        if k < B:                                          # keep the partial letter, marked by steps_done
            g.steps_done.append(int(np.isfinite(g.observed[k, :, 0]).sum()))
        keep = [i for i, d in enumerate(g.steps_done) if d > 0]
        for name in ("observed", "predictions", "commands", "eps", "layer_error"):
            setattr(g, name, getattr(g, name)[keep])
        g.labels = [labels[i] for i in keep]
        g.steps_done = [g.steps_done[i] for i in keep]
    g.clipping = loop.stats.to_dict()
    if isinstance(error, BackendError):
        raise GenerationAborted(str(error), g) from error
    return g


# --- references and scores ------------------------------------------------------------------
def reference_for(mem, reference: str | Path | Dataset | None = None) -> Dataset:
    """The training trajectories to compare with: ``reference``, else the model's training data
    (its recorded source, when that file still exists), else the built-in alphabet."""
    if reference is None or str(reference) == "auto":
        src = (mem.meta.get("data") or {}).get("source")
        reference = src if src and Path(str(src)).is_file() else "builtin"
    ds = load_dataset(reference).first_per_class()
    missing = [c for c in mem.classes if c not in ds.classes]
    if missing and len(missing) == len(mem.classes):
        raise DatasetError(f"the reference has none of the model's classes ({''.join(mem.classes)[:30]})")
    return ds


def reference_array(ref: Dataset, labels, steps: int) -> np.ndarray:
    out = []
    for l in labels:
        if l not in ref.classes:
            raise DatasetError(f"the reference has no class {l!r}")
        r = ref.trajectories[ref.classes.index(l)].astype(np.float64)
        if len(r) != steps:
            t0, t1 = np.linspace(0, 1, len(r)), np.linspace(0, 1, steps)
            r = np.stack([np.interp(t1, t0, r[:, d]) for d in range(3)], axis=1)
        out.append(r)
    return np.stack(out) if out else np.zeros((0, steps, 3))


def dtw_table(generated: np.ndarray, reference: np.ndarray, labels) -> dict:
    per = {l: dtw_score(g, r) for l, g, r in zip(labels, generated, reference)}
    v = np.array(list(per.values()))
    return {"per_letter": per, "mean": float(v.mean()) if len(v) else None,
            "sd": float(v.std()) if len(v) else None}


# --- perturbation metrics -------------------------------------------------------------------
def recovery_metrics(perturbed: np.ndarray, unperturbed: np.ndarray, reference: np.ndarray,
                     p: Perturbation, tolerance: float = 0.005) -> dict:
    """Metrics of one letter: deviation = |perturbed - unperturbed| (m) of the measured paths."""
    dev = np.linalg.norm(perturbed - unperturbed, axis=-1)
    T = len(dev)
    after = dev[p.start:]
    peak = float(after.max()) if len(after) else 0.0
    peak_step = int(p.start + after.argmax()) if len(after) else p.start
    # steps after the last disturbed step until it is (and stays) within tolerance
    out_of_tol = np.nonzero(dev[p.end + 1:] > tolerance)[0]
    if len(out_of_tol) == 0:
        recovery = 0
    elif out_of_tol[-1] + p.end + 1 == T - 1:
        recovery = None                                     # still out at the end
    else:
        recovery = int(out_of_tol[-1] + 1)
    return {"peak_deviation": peak, "peak_step": peak_step, "recovery_steps": recovery,
            "deviation_at_end": float(dev[-1]),
            "dtw_after": dtw_score(perturbed[p.start:], reference[p.start:]),
            "dtw_after_unperturbed": dtw_score(unperturbed[p.start:], reference[p.start:]),
            "dtw": dtw_score(perturbed, reference)}


def summarize_recovery(per_letter: dict) -> dict:
    vals = list(per_letter.values())
    rec = [v["recovery_steps"] for v in vals]
    ok = [r for r in rec if r is not None]
    return {"peak_deviation_mean": float(np.mean([v["peak_deviation"] for v in vals])),
            "recovery_steps_mean": float(np.mean(ok)) if ok else None,
            "not_recovered": sum(r is None for r in rec),
            "dtw_after_mean": float(np.mean([v["dtw_after"] for v in vals])),
            "dtw_after_unperturbed_mean": float(np.mean([v["dtw_after_unperturbed"] for v in vals])),
            "dtw_mean": float(np.mean([v["dtw"] for v in vals]))}


def perturb(models: dict, backend: Backend, labels, perturbation: Perturbation, reference: Dataset | None = None,
            tolerance: float = 0.005, open_loop: bool = True, limits: SafetyLimits | None = None,
            realtime: bool = False, on_run: Callable[[str, bool], None] | None = None,
            on_step: Callable[[str, int, dict], None] | None = None) -> dict:
    """Side by side: each model in closed loop (and the first one open loop), unperturbed and
    perturbed, on the same backend.  ``models`` is {name: MotorMemory}, the first being the main.
    Returns {"modes": {mode: {"per_letter": ..., "summary": ...}}, "runs": {mode: (clean, pert)}}.
    """
    labels = list(labels)
    names = list(models)
    modes = [(n, models[n], True) for n in names]
    if open_loop:
        modes.insert(1, ("open_loop", models[names[0]], False))
    main = models[names[0]]
    ref = reference if reference is not None else reference_for(main)
    out = {"perturbation": perturbation.to_dict(), "tolerance": tolerance, "modes": {}, "runs": {}}
    for mode, mem, closed in modes:
        runs = []
        for pert in (None, perturbation):
            if on_run is not None:
                on_run(mode, pert is not None)
            g = generate(mem, backend, labels, closed_loop=closed, perturbation=pert, limits=limits, realtime=realtime,
                         on_step=on_step)
            runs.append(g)
            if g.interrupted:
                raise KeyboardInterrupt
        clean, pert = runs
        R = reference_array(ref, labels, clean.observed.shape[1])
        per = {l: recovery_metrics(pert.observed[i], clean.observed[i], R[i], perturbation, tolerance)
               for i, l in enumerate(labels)}
        out["modes"][mode] = {"closed_loop": closed, "per_letter": per, "summary": summarize_recovery(per),
                              "dtw_unperturbed": dtw_table(clean.observed, R, labels)["mean"]}
        out["runs"][mode] = (clean, pert)
    return out
