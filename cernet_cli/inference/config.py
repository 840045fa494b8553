"""What an inference run is told (``InferConfig`` and its enums) and what it returns
(``StepResult`` per step, ``InferResult`` per batch).
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy is imported where it computes: `cernet --help` stays light
    import numpy as np

from cernet_cli import constants as K

ONEHOT_LOGIT = 5.0


class Optimizer(str, enum.Enum):
    sgd = "sgd"
    adam = "adam"
    norm = "norm"


class Regen(str, enum.Enum):
    zero = "zero"
    open = "open"
    feedback = "feedback"


class Kernel(str, enum.Enum):
    auto = "auto"  # numba for a single trial (live use) when numba imports, else torch
    torch = "torch"
    numba = "numba"


def _numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


class Param(str, enum.Enum):
    raw = "raw"
    softmax = "softmax"


class Init(str, enum.Enum):
    noise = "noise"
    onehot = "onehot"


class CStep(str, enum.Enum):
    grad = "grad"  # dL/dC back-propagated through the hierarchy and the window (the paper's Eq. 10)
    local = "local"  # the released code's local rule: sum_t e_h[top] W_c (inference/release.py)


class Method(str, enum.Enum):
    synthesis = "synthesis"  # analysis by synthesis: one regenerated hypothesis per class (recognisers.py)
    past = "past"  # the paper's past reconstruction: gradient steps on C (reconstruction.py)


class Hypotheses(str, enum.Enum):
    auto = "auto"  # per-demonstration class vectors when the calibration has them, else one-hot
    onehot = "onehot"
    demos = "demos"
    both = "both"


TIME_SCALES = (0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15)
TIME_SHIFTS = (-4.0, -2.0, 0.0, 2.0, 4.0)
VELOCITY_WEIGHTS = (2.0, 3.0, 5.0, 8.0)  # the velocity weights calibration chooses from (by the NLL)
OUT_OF_STEP_HINT = 0.08  # calibration suggests --end-window when the training takes of a class are
# out of step by more than this fraction of the steps observed at 25 % (median; the simulated
# person's recordings 0.12, where the window helped; PbDlib handwriting 0.04, where it did not)
DEFAULT_VELOCITY_WEIGHT = 5.0  # the weight of an uncalibrated recogniser (and of every calibration
# before the weight was fitted)


@dataclass
class InferConfig:
    method: str = "synthesis"  # "past": the paper's past reconstruction (the settings below to seed)
    # --- recognition by synthesis (inference/recognisers.py) ---
    hypotheses: str = "auto"  # onehot | demos (one fitted C per training demo) | both | auto
    velocity_weight: float | None = None  # cost = |dx|^2 + w^2 |dv|^2 per step (scaled units); None:
    # fitted with the temperature on the calibration takes, from VELOCITY_WEIGHTS (uncalibrated: 5)
    time_scales: tuple = TIME_SCALES  # re-timings of every hypothesis: t -> a t + b
    time_shifts: tuple = TIME_SHIFTS
    offset_prior: float | None = 30.0  # infer a translation (its Gaussian prior's weight, steps); None: none
    cost: str = "dtw"  # "dtw": DTW of the prefix against each hypothesis's same-length prefix
    # (position + velocity, no translation); "grid": the re-timing grid
    band: int = 0  # dtw: Sakoe-Chiba band |i - j| <= band steps (0: none)
    end_window: float = 0.0  # dtw: after n observed steps the prefix may end at any hypothesis step
    # within +- round(end_window * n) of n (0: at n, both ends aligned); for timing that drifts
    # during a demonstration (docs/inference.md "Where the prefix ends")
    temperature: float | None = None  # softmax temperature, flat; None: the calibrated curve (or 1)
    refine: int = 0  # gradient steps on C per control step refining the best classes'
    # hypotheses on the observed prefix (inference/refine.py); 0: off
    refine_top: int = 3  # how many of the best classes are refined at once
    refine_prior: float = 0.1  # weight of ||C - C_0||^2 (C_0 the stored take it started from)
    # --- past reconstruction (inference/reconstruction.py; the paper) ---
    alpha_c: float = K.ALPHA_C
    window: int = K.WINDOW
    iters: int = K.N_ITER
    optimizer: str = "adam"  # "sgd" is the paper's rule (see paper())
    regen: str = "zero"
    every: int = 1  # update C every k-th step (and always at the last)
    restarts: int = 1
    c_std: float = K.C_INIT_STD
    param: str = "softmax"  # "raw": C itself is optimised (paper); "softmax": C = softmax(z),
    # z optimised (z starts as the N(0, c_std^2) noise): C stays on the
    # simplex spanned by the one-hot vectors the network was trained on
    init: str = "noise"  # "noise": N(0, c_std^2) (paper); "onehot": K restarts, one per
    # class one-hot, each plus the N(0, c_std^2) noise
    horizon: int = 0  # steps of future prediction per step (0 = none)
    kernel: str = "auto"  # "numba": the single-trial kernel below (~7x faster than torch at
    # batch 1); "torch": batched; "auto": numba for one trial, else torch
    seed: int = 0
    c_step: str = "grad"  # "local": the released local C rule (needs regen "zero"; see
    # inference/release.py), its error chain with rates alpha[0], alpha_h
    alpha_h: float = 0.05  # upper-layer posterior rate of the local rule (the released 0.05)

    def __post_init__(self):
        for name, kind in (
            ("optimizer", Optimizer),
            ("regen", Regen),
            ("kernel", Kernel),
            ("param", Param),
            ("init", Init),
            ("c_step", CStep),
            ("method", Method),
            ("hypotheses", Hypotheses),
        ):
            try:
                setattr(self, name, kind(getattr(self, name)).value)
            except ValueError:
                raise ValueError(f"{name} must be one of {[k.value for k in kind]}, got {getattr(self, name)!r}") from None
        for name in ("window", "iters", "every", "restarts"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
            setattr(self, name, int(getattr(self, name)))
        if not (math.isfinite(self.alpha_c) and self.alpha_c > 0):
            raise ValueError(f"alpha_c must be > 0, got {self.alpha_c}")
        if self.c_std < 0 or self.horizon < 0:
            raise ValueError("c_std and horizon must be >= 0")
        if self.c_step == "local" and self.regen != "zero":
            raise ValueError("c_step 'local' regenerates the past from a zero state: it needs regen 'zero'")
        self.time_scales = tuple(float(a) for a in self.time_scales)
        self.time_shifts = tuple(float(b) for b in self.time_shifts)
        if not self.time_scales or not self.time_shifts or min(self.time_scales) <= 0:
            raise ValueError("time_scales (each > 0) and time_shifts must be non-empty")
        if self.velocity_weight is not None and not (math.isfinite(self.velocity_weight) and self.velocity_weight >= 0):
            raise ValueError(f"velocity_weight must be >= 0, got {self.velocity_weight}")
        if self.cost not in ("grid", "dtw") or int(self.band) < 0:
            raise ValueError(f"cost must be 'grid' or 'dtw' and band >= 0, got {self.cost!r}, {self.band}")
        self.band = int(self.band)
        if not (math.isfinite(self.end_window) and 0 <= self.end_window < 1) or (self.end_window and self.cost != "dtw"):
            raise ValueError(f"end_window must be in [0, 1) and needs cost 'dtw', got {self.end_window} (cost {self.cost!r})")
        self.end_window = float(self.end_window)
        if self.offset_prior is not None and not self.offset_prior >= 0:
            raise ValueError(f"offset_prior must be >= 0 (or None), got {self.offset_prior}")
        self._check_refine()
        if self.temperature is not None and not (math.isfinite(self.temperature) and self.temperature > 0):
            raise ValueError(f"temperature must be > 0 (or None), got {self.temperature}")

    def _check_refine(self) -> None:
        self.refine, self.refine_top = int(self.refine), int(self.refine_top)
        if self.refine < 0 or self.refine_top < 1 or not (math.isfinite(self.refine_prior) and self.refine_prior >= 0):
            raise ValueError(
                f"refine must be >= 0, refine_top >= 1 and refine_prior >= 0, got {self.refine}, "
                f"{self.refine_top}, {self.refine_prior}"
            )
        if self.refine and self.cost != "dtw":
            raise ValueError("refine needs cost 'dtw' (the refinement descends the DTW of the prefix)")
        if self.refine and self.end_window:
            raise ValueError("refine aligns the prefix's end with step n: it cannot be combined with end_window")

    @classmethod
    def paper(cls, **kw) -> "InferConfig":
        """The paper's rule exactly: plain gradient descent on raw C, alpha_c 2.5e-2, W 50, 15 iterations."""
        return cls(**{"method": "past", "optimizer": "sgd", "param": "raw", "regen": "zero", **kw})

    def to_dict(self) -> dict:
        return asdict(self)


def scoring_config(cfg: InferConfig, cal=None) -> InferConfig:
    """``cfg`` with the velocity weight the cost uses: its own when given, else the one ``cal`` (a
    ``calibration.Calibration`` or None) was fitted at, else ``DEFAULT_VELOCITY_WEIGHT``
    (uncalibrated, or a calibration from before the weight was fitted)."""
    if cfg.velocity_weight is not None:
        return cfg
    from dataclasses import replace

    w = cal.velocity_weight if cal is not None and cal.velocity_weight is not None else DEFAULT_VELOCITY_WEIGHT
    return replace(cfg, velocity_weight=w)


@dataclass
class StepResult:
    """What one control step gives (for one trial)."""

    t: int
    C: np.ndarray  # (K,)
    top: list[int]  # class indices, best first (all K)
    labels: list[str]  # the same as class names
    scores: np.ndarray  # softmax(C) in `top` order (a display aid, not the confidence)
    mse: float  # past-reconstruction MSE (scaled units): the confidence
    future: np.ndarray | None  # (horizon, 3) metres
    step_ms: float
    observed: np.ndarray | None = None  # (3,) metres: this step's observation (for live views)
    past: np.ndarray | None = None  # (L, 3) metres: the last past reconstruction over the window

    @property
    def top1(self) -> str:
        return self.labels[0]

    @property
    def top2(self) -> str:
        return self.labels[1] if len(self.labels) > 1 else self.labels[0]


@dataclass
class InferResult:
    """A batch of B trials observed for T steps."""

    C_history: np.ndarray  # (B, T, K) C of the best restart after every step
    mse_history: np.ndarray  # (B, T) its past-reconstruction MSE
    classes: list[str]
    config: InferConfig
    wall_s: float
    step_ms: np.ndarray  # (T,) wall time of each step for the whole batch
    window_steps: int = 0  # network steps evaluated (forward+backward), all trials
    cost_history: np.ndarray | None = None  # synthesis: (B, T, K) class costs
    temperature: float | None = None  # synthesis: the softmax temperature used (at 100 % observed)
    temperature_curve: dict | None = None  # synthesis: the temperature per observed steps (TemperatureCurve.to_json)
    hypotheses: dict | None = None  # synthesis: which hypotheses, how many

    @property
    def probabilities(self) -> np.ndarray:
        """(B, T, K) p(class | prefix): synthesis's C_history itself; past reconstruction: softmax(C)."""
        if self.config.method == "synthesis":
            return self.C_history
        import numpy as np

        z = self.C_history - self.C_history.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)

    @property
    def C(self) -> np.ndarray:
        """(B, K) final C."""
        return self.C_history[:, -1]

    @property
    def mse(self) -> np.ndarray:
        """(B,) final past-reconstruction MSE (the confidence)."""
        return self.mse_history[:, -1]

    @property
    def top1(self) -> np.ndarray:
        import numpy as np

        return np.argsort(-self.C, axis=1)[:, 0]

    @property
    def top2(self) -> np.ndarray:
        import numpy as np

        return np.argsort(-self.C, axis=1)[:, 1]

    def top_history(self, k: int = 2) -> np.ndarray:
        """(B, T, k) class indices at every step."""
        import numpy as np

        return np.argsort(-self.C_history, axis=2)[:, :, :k]


# --- named sets of settings (cernet infer --settings) ----------------------------------------------
RELEASE_ALPHA_C_MULTI = 1000.0
RELEASE_ALPHA_C_SINGLE = 40.0
RELEASE_ALPHA_H = 0.05
RELEASE_C_STD = 0.05
WHOLE_PAST = 1_000_000  # a window longer than any trial: the whole past [0, t]


def release_config(n_layers: int, **kw) -> InferConfig:
    """The released recognition rule for a model of ``n_layers`` layers (fields in ``kw`` win)."""
    base = dict(
        method="past",
        alpha_c=RELEASE_ALPHA_C_MULTI if n_layers > 1 else RELEASE_ALPHA_C_SINGLE,
        window=WHOLE_PAST,
        iters=15,
        optimizer="sgd",
        param="raw",
        regen="zero",
        init="noise",
        restarts=1,
        every=1,
        c_std=RELEASE_C_STD,
        kernel="torch",
        c_step="local",
        alpha_h=RELEASE_ALPHA_H,
    )
    return InferConfig(**{**base, **kw})


NAMED_SETTINGS = ("default", "paper", "release")


def named_config(name: str, n_layers: int, **kw) -> InferConfig:
    """The settings ``name``: ``default`` (today's defaults), ``paper`` (the paper's text: gradient on
    raw C, alpha_c 2.5e-2, W 50) or ``release`` (the authors' released rule, inference/release.py);
    fields in ``kw`` win."""
    if name == "default":
        return InferConfig(**kw)
    if name == "paper":
        return InferConfig.paper(**kw)
    if name == "release":
        return release_config(n_layers, **kw)
    raise ValueError(f"the named settings are {', '.join(NAMED_SETTINGS)}, not {name!r}")
