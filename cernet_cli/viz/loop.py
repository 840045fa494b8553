"""The adapter between a live loop's per-step callback and the logger."""

from __future__ import annotations

from cernet_cli.viz.arm import _forces, _joints, find_arm
from cernet_cli.viz.logger import Frame, Viz


# --- hooks for the live loops ------------------------------------------------------------
def chain(*fns):
    """One callback calling every non-None one in turn (a progress bar and the viz hook)."""
    fns = [f for f in fns if f is not None]

    def call(*args):
        for f in fns:
            f(*args)

    return call


class LoopViz:
    """Adapts the live loops' callbacks to a Viz (record, generate, perturb).

    ``on_step`` matches ``experiments.generate.LiveOptions(on_step=...)`` (label, t, record), ``on_record_step``
    and ``on_letter`` match ``experiments.record.RecordOptions``' ``on_step`` and ``on_letter``; ``on_run`` matches
    ``LiveOptions(on_run=...)``.
    ``horizon`` steps of future prediction every ``future_every`` steps are what it asks the
    generation loop for (``LiveOptions(..., **hook.future)``); the loop computes them, the hook only logs.
    ``truth`` (a Dataset) draws each letter's training trajectory; ``takes`` ((B, T, 3), one
    per run in run order, as ``cernet generate --takes`` reproduces them) draws each run's own take
    instead, each letter's runs noted "take #1", "take #2", ... in the viewer.
    The backend's features set the logger's clock: a simulator's steps are its time (``step`` x
    control period), a robot runs on the wall clock.
    """

    def __init__(
        self,
        viz: Viz,
        backend=None,
        truth=None,
        perturbation=None,
        horizon: int = 20,
        future_every: int = 10,
        mode: str = "",
        takes=None,
    ):
        self.viz, self.backend, self.truth = viz, backend, truth
        self.takes = takes
        self._run = -1  # the index of the generation run on_step is logging
        self._seen: dict[str, int] = {}  # runs of each label so far (take numbers)
        self.perturbation = perturbation
        self.horizon, self.future_every = int(horizon), max(1, int(future_every))
        self.mode = mode
        self._active = None  # the perturbation of the current run
        self._label = None
        self._arm_checked = False
        self._clock_set = False

    def _clock(self):
        f = getattr(self.backend, "features", None)
        if self._clock_set or f is None:
            return
        self._clock_set = True
        self.viz.set_clock(float(f.control_period), simulated=bool(f.simulated))

    def _arm(self):
        self._clock()
        if not self._arm_checked and self.backend is not None and not self.viz.has_arm:
            self._arm_checked = True
            a = find_arm(self.backend)
            if a is not None:
                self.viz.set_arm(*a)

    def _ref(self, label):
        ds = self.truth
        if ds is None or label not in getattr(ds, "classes", ()):
            return None
        return ds.trajectories[ds.classes.index(label)]

    def on_run(self, mode: str, perturbed: bool) -> None:
        self.mode = f"{mode}, {'perturbed' if perturbed else 'unperturbed'}"
        self._active = self.perturbation if perturbed else None
        self._label = None

    def on_letter(self, letter: str, k: int = 0, truth=None) -> None:
        self._arm()
        self.viz.begin(
            letter,
            self.mode or "record",
            truth=self._ref(letter) if truth is None else truth,
            note=f"#{k + 1}" if k else "",
        )

    def on_record_step(self, t: int, x) -> None:
        self._clock()
        self.viz.step(t, Frame(observed=x, joints=_joints(self.backend)))

    def on_infer_step(self, t: int, r) -> None:
        """``inference.recognise_live(on_step=...)``: (t, StepResult)."""
        self._clock()
        self.viz.step(
            t,
            Frame(
                observed=getattr(r, "observed", None),
                future=getattr(r, "future", None),
                past=getattr(r, "past", None),
                class_vector=r.C,
                top=r.top,
                confidence=r.mse,
                joints=_joints(self.backend),
            ),
        )

    @property
    def future(self) -> dict:
        """What to ask the generation loop for: ``LiveOptions(..., **hook.future)``."""
        return {"future_horizon": self.horizon, "future_every": self.future_every}

    def on_step(self, label: str, t: int, rec) -> None:
        """``LiveOptions(on_step=...)``: (label, t, GenStep); logs only, computes nothing."""
        if label != self._label or t == 0:
            self._arm()
            self._label, self._run = label, self._run + 1
            if self.takes is None:
                self.viz.begin(label, self.mode, truth=self._ref(label))
            else:  # --takes: each run against the take it reproduces
                self._seen[label] = self._seen.get(label, 0) + 1
                own = self.takes[self._run] if self._run < len(self.takes) else None
                self.viz.begin(label, self.mode, truth=own, note=f"take #{self._seen[label]}")
        p = self._active
        self.viz.step(
            t,
            Frame(
                observed=rec.observed,
                predicted=rec.prediction,
                future=rec.future,
                layer_errors=rec.layer_error,
                class_vector=rec.C if len(rec.C) else None,
                disturbance=None if p is None else p.active(t),
                joints=_joints(self.backend),
                forces=_forces(self.backend),
            ),
        )
