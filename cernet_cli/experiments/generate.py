"""Closed-loop generation and perturbation on a backend (paper Sec. 4.2-4.3).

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

from cernet_cli.data.dataset import Dataset
from cernet_cli.experiments.record import check_options
from cernet_cli.metrics.recovery import Perturbation
from cernet_cli.readers import settings
from cernet_cli.robot.backend import Backend, BackendError
from cernet_cli.robot.loop import ControlLoop
from cernet_cli.robot.safety import SafetyLimits


# --- one run ------------------------------------------------------------------------------
@dataclass
class GenStep:
    """One step of a generation run, as the loop hands it to ``on_step`` (and so to the viewer)."""

    label: str
    t: int
    prediction: np.ndarray  # (3,) m, the prior prediction the arm was sent towards
    observed: np.ndarray  # (3,) m, the measured tip
    fed: np.ndarray  # (3,) m, what the model was fed (observed + any offset)
    command: np.ndarray  # (3,) m, the bounded target the backend got
    eps: np.ndarray  # (3,) prediction error, normalised units
    layer_error: np.ndarray  # (N,) |e^n| per layer
    C: np.ndarray  # (K,) the class vector the network was given
    future: np.ndarray | None = None  # (H, 3) m, open-loop prediction of the next steps, when asked


class GenerationAborted(BackendError):
    """The robot failed mid-run; ``partial`` holds the letters and steps measured before it."""

    def __init__(self, message: str, partial: "Generation"):
        super().__init__(message)
        self.partial = partial


@dataclass
class Generation:
    """What a generation run measured, letter by letter (all metres, (B, T, ...))."""

    labels: list[str]
    observed: np.ndarray  # measured tip positions (what the model was fed, before any offset)
    predictions: np.ndarray  # the model's prior predictions x_t
    commands: np.ndarray  # the bounded targets the backend got
    eps: np.ndarray  # prediction error (normalised units), zero in open loop
    layer_error: np.ndarray  # |e^n| per layer (B, T, N)
    closed_loop: bool = True
    perturbation: dict | None = None
    clipping: dict = field(default_factory=dict)
    interrupted: bool = False
    steps_done: list[int] = field(default_factory=list)
    # per letter with at least one measured step, in order: {"joints": [...], "timestamps": [...]} (log_step)
    joint_log: dict[int, dict] = field(default_factory=dict)

    def dataset(self, dt: float, metadata: dict | None = None) -> Dataset:
        """The finished letters in the dataset format (a partial letter is only in save_steps)."""
        full = self.finished
        if not full:
            raise ValueError("no finished letter to save")
        return Dataset(self.observed[full], [self.labels[i] for i in full], dt, dict(metadata or {}))

    @property
    def finished(self) -> list[int]:
        """Indices of the letters that ran to the end (a stop part-way leaves one unfinished)."""
        T = self.observed.shape[1]
        return [i for i, d in enumerate(self.steps_done or [T] * len(self.labels)) if d == T]

    def upto(self, k: int) -> "Generation":
        """The first ``k`` letters (all finished): what is written as each letter finishes."""
        cut = {n: getattr(self, n)[:k] for n in ("observed", "predictions", "commands", "eps", "layer_error")}
        return Generation(
            self.labels[:k],
            **cut,
            closed_loop=self.closed_loop,
            perturbation=self.perturbation,
            clipping=dict(self.clipping),
            steps_done=list(self.steps_done[:k]),
            joint_log={b: v for b, v in self.joint_log.items() if b < k},
        )

    def score(self, truth: Dataset, takes: np.ndarray | None = None) -> dict:
        """The paper's DTW of every finished letter against its truth (metrics.dtw.dtw_table):
        its class's first take in ``truth``, or with ``takes`` (B, T', 3: the take each run
        reproduced, in run order) that take, keyed 'a#1', 'a#2', ... (``take_names``)."""
        from cernet_cli.data.truth import resample, truth_array
        from cernet_cli.metrics.dtw import dtw_table

        full, T = self.finished, self.observed.shape[1]
        if takes is None:
            labels = [self.labels[i] for i in full]
            R = truth_array(truth, labels, T)
        else:
            names = take_names(self.labels)
            labels = [names[i] for i in full]
            R = np.stack([resample(takes[i], T) for i in full]) if full else np.zeros((0, T, 3))
        return dtw_table(self.observed[full], R, labels)

    def log_step(self, b: int, t: int, backend: Backend) -> None:
        """Keep the joint positions and the timestamp of step ``t`` of letter ``b`` (for save_steps)."""
        import time

        from cernet_cli.experiments.record import log_sample

        log = self.joint_log.setdefault(b, {})
        if t == 0:
            log["start"] = time.perf_counter()
        log_sample(log, backend, t, log["start"])

    def joint_arrays(self) -> dict:
        """``joints`` (B, T, J) rad, ``joint_names``, ``timestamps`` (B, T) s, NaN after the last
        logged step; the joint arrays only where the backend reported joints at every step."""
        from cernet_cli.experiments.record import logged_arrays

        B, T = self.observed.shape[:2]
        per = [logged_arrays(self.joint_log[b]) for b in sorted(self.joint_log)][:B]
        if len(per) != B or not B:
            return {}
        stamps = np.full((B, T), np.nan)
        for b, (_, _, st) in enumerate(per):
            if st is not None:
                stamps[b, : len(st)] = st
        out: dict = {"timestamps": stamps}
        names = per[0][0]
        if names is not None and all(p[0] == names and p[1] is not None for p in per):
            q = np.full((B, T, len(names)), np.nan)
            for b, (_, j, _) in enumerate(per):
                if j is not None:
                    q[b, : len(j)] = j
            out.update(joints=q, joint_names=np.array(names, dtype=str))
        return out

    def save_steps(self, path: str | Path) -> Path:
        """Per-step predictions, observations, commands and layer errors (.npz, atomic); where the
        run logged them, joint positions (``joints``, ``joint_names``) and ``timestamps``.  A letter
        stopped part-way is marked by ``finished`` False and its ``steps_done`` (NaN after them)."""
        from cernet_cli.files import write_npz

        arrays = dict(
            labels=np.array(self.labels, dtype=str),
            observed=self.observed,
            predictions=self.predictions,
            commands=self.commands,
            eps=self.eps,
            layer_error=self.layer_error,
            steps_done=np.array(self.steps_done or [self.observed.shape[1]] * len(self.labels), dtype=np.int64),
            finished=np.array([i in set(self.finished) for i in range(len(self.labels))], dtype=bool),
            closed_loop=np.bool_(self.closed_loop),
            **self.joint_arrays(),
        )
        return write_npz(path, arrays)


def take_names(labels) -> list[str]:
    """'a#1', 'a#2', 'b#1', ...: each label numbered by its occurrence (the takes of a class, in order)."""
    seen: dict[str, int] = {}
    out = []
    for l in labels:
        seen[l] = seen.get(l, 0) + 1
        out.append(f"{l}#{seen[l]}")
    return out


def check_model_fits(mem, labels, steps: int, limits: SafetyLimits, tolerance: float) -> None:
    """Refuse a model whose open-loop predictions leave the workspace (another robot, frame or
    unit): bounded targets would only be clipped, and the arm driven along the box's walls."""
    from cernet_cli.robot.safety import check_predictions

    if not hasattr(mem, "open_loop"):  # a stand-in memory (tests): the loop's bounds alone
        return
    check_predictions(
        mem.open_loop(list(labels), steps), limits, tolerance, what=f"the model ({mem.meta.get('path', 'checkpoint')})"
    )


def approach(loop: ControlLoop, x0: np.ndarray, steps: int, label: str = "") -> None:
    """From home towards the model's first prediction ``x0``: up to ``steps`` bounded moves.

    A robot that refuses a move here (no joint solution, a joint jump) is said with where the
    model's first point is: a model that has not learned the letter (its first prediction far
    from the letters it was trained on, e.g. against the torso) asks for a start the arm cannot
    reach, which no IK can fix (issue 27, item 19)."""
    home = loop.observe().copy()
    for k in range(steps):
        if np.linalg.norm(loop.last_obs - x0) < 1e-3:
            break
        try:
            loop.move(x0)
        except BackendError as e:
            raise BackendError(
                f"{e} -- on the approach to letter {label!r}, tick {k + 1}: the model's first point "
                f"{np.round(x0, 3).tolist()} m is {np.linalg.norm(x0 - home):.2f} m from the arm's home "
                f"{np.round(home, 3).tolist()} m; a model that has not learned the letter (or was trained "
                "in another frame) starts where this arm cannot reach"
            ) from None
        loop.observe()
    loop.reset_clock()


def _run_vectors(mem, class_vectors, B: int):
    """``generate``'s class_vectors as a (B, K) tensor (None: each class's one-hot)."""
    if class_vectors is None:
        return None
    import torch

    vectors = torch.as_tensor(np.asarray(class_vectors, dtype=np.float64))
    if tuple(vectors.shape) != (B, len(mem.classes)):
        raise ValueError(f"class_vectors must be ({B}, {len(mem.classes)}): one per label, got {tuple(vectors.shape)}")
    return vectors


def _class_vector(stepper) -> np.ndarray:
    C = getattr(stepper, "C", None)
    return np.zeros(0) if C is None else np.asarray(C[0].cpu().numpy() if hasattr(C, "cpu") else C[0])


@dataclass(frozen=True)
class LiveOptions:
    """How a live run on a backend is driven and watched (``generate``, ``perturb``): the settings
    of the loop and the hooks it calls, checked once when built (a ValueError names the field).

    ``limits``: the safety box and max step (None: the backend's); ``realtime``: one control period
    per tick on the wall clock; ``approach_steps``: bounded moves from home towards the model's first
    prediction before each letter; ``future_horizon`` H > 0: every ``future_every`` steps the step
    record carries the open-loop prediction of the next H steps (extra forward passes inside the
    tick: only ask when something shows them).  Hooks: ``on_step(label, t, GenStep)`` after every
    step; ``on_letter(g)`` after every finished letter, with ``g`` the letters finished so far
    (``Generation.upto``); ``on_run(mode, perturbed)`` before each run of ``perturb``."""

    limits: SafetyLimits | None = None
    realtime: bool = False
    approach_steps: int = 20
    future_horizon: int = 0
    future_every: int = 10
    on_step: Callable[[str, int, GenStep], None] | None = None
    on_letter: Callable[[Generation], None] | None = None
    on_run: Callable[[str, bool], None] | None = None

    def __post_init__(self) -> None:
        counts = {"approach_steps": ("int", 0, 0), "future_horizon": ("int", 0, 0), "future_every": ("int", 1, 1)}
        check_options(self, {"realtime": "bool", **counts}, ValueError)
        if self.limits is not None and not isinstance(self.limits, SafetyLimits):
            raise ValueError(f"LiveOptions: limits must be a SafetyLimits or None, got {type(self.limits).__name__}")


def live_options(options: LiveOptions | None) -> LiveOptions:
    """``options``, or the defaults for None; anything else (a dict of them) is a TypeError."""
    return settings(options, LiveOptions, "options")


def _check_run(mem, backend: Backend, labels: list, perturbation: Perturbation | None) -> None:
    """Before the arm moves: the letters are the model's, the backend follows targets (and can be
    pushed, for a push)."""
    mem.class_ids(labels)  # unknown letters: one clear error
    if not backend.features.can_move:
        raise BackendError(f"backend {backend.name!r} cannot follow targets")
    if perturbation is not None and perturbation.kind == "push" and not backend.features.can_push:
        raise BackendError(f"backend {backend.name!r} cannot be pushed; use the 'offset' perturbation")


def generate(
    mem,
    backend: Backend,
    labels,
    steps: int | None = None,
    closed_loop: bool = True,
    perturbation: Perturbation | None = None,
    options: LiveOptions | None = None,
    class_vectors: np.ndarray | None = None,
) -> Generation:
    """Generate ``labels`` one after the other on a connected ``backend`` with the model ``mem``;
    ``class_vectors`` (B, K): each run's class vector instead of its class's one-hot (a training
    take's learnt vector, ``MotorMemory.take_codes``, reproduces that take).

    Before each letter the arm goes home, then towards the model's first prediction for up to
    ``approach_steps`` ticks (bounded moves, the model not stepped), as a robot would.
    ``options`` (a ``LiveOptions``; None: its defaults) drive the loop and its hooks; ``on_letter``
    is where the CLI writes the letters finished so far, so a SIGKILL loses at most the current one.
    Ctrl-C stops cleanly: the letters (and steps) done so far are kept.
    """
    o, labels, error = live_options(options), list(labels), None
    _check_run(mem, backend, labels, perturbation)
    T, B, N = int(steps or mem.steps), len(labels), len(mem.config.nodes)
    vectors = _run_vectors(mem, class_vectors, B)
    g = Generation(
        labels,
        np.full((B, T, 3), np.nan),
        np.full((B, T, 3), np.nan),
        np.full((B, T, 3), np.nan),
        np.zeros((B, T, 3)),
        np.zeros((B, T, N)),
        closed_loop,
        perturbation.to_dict() if perturbation else None,
    )
    loop = ControlLoop(backend, o.limits, realtime=o.realtime)
    check_model_fits(mem, labels, T, loop.limits, loop.tolerance)  # before the arm moves
    try:
        for b, label in enumerate(labels):
            loop.home()
            if backend.features.can_compliant:
                backend.set_compliant(False)
            stepper = mem.start([label]) if vectors is None else mem.start([label], vectors[b : b + 1])
            C = _class_vector(stepper)  # fixed for the letter: copied once, not per step
            approach(loop, stepper.predict()[0], o.approach_steps, label)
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
                g.log_step(b, t, backend)
                g.eps[b, t], g.layer_error[b, t] = rec.eps[0], rec.layer_error[0]
                done = t + 1
                if o.on_step is not None:
                    future = stepper.future(o.future_horizon)[0] if o.future_horizon and t % o.future_every == 0 else None
                    o.on_step(
                        label, t, GenStep(label, t, x_pred, obs, fed, g.commands[b, t], rec.eps[0], rec.layer_error[0], C, future)
                    )
            g.steps_done.append(done)
            if o.on_letter is not None:
                g.clipping = loop.stats.to_dict()
                o.on_letter(g.upto(b + 1))
    except (KeyboardInterrupt, BackendError) as e:  # keep what was measured before it
        g.interrupted = True
        error = e
        k = len(g.steps_done)
        if k < B:  # keep the partial letter, marked by steps_done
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
