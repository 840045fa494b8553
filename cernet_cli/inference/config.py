"""What an inference run is told (``InferConfig`` and its enums) and what it returns
(``StepResult`` per step, ``InferResult`` per batch).
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:                  # numpy is imported where it computes: `cernet --help` stays light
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
    auto = "auto"       # numba for a single trial (live use) when numba imports, else torch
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
    grad = "grad"       # dL/dC back-propagated through the hierarchy and the window (the paper's Eq. 10)
    local = "local"     # the released code's local rule: sum_t e_h[top] W_c (inference/reference.py)


@dataclass
class InferConfig:
    alpha_c: float = K.ALPHA_C
    window: int = K.WINDOW
    iters: int = K.N_ITER
    optimizer: str = "adam"             # "sgd" is the paper's rule (see paper())
    regen: str = "zero"
    every: int = 1                      # update C every k-th step (and always at the last)
    restarts: int = 1
    c_std: float = K.C_INIT_STD
    param: str = "softmax"              # "raw": C itself is optimised (paper); "softmax": C = softmax(z),
                                        # z optimised (z starts as the N(0, c_std^2) noise): C stays on the
                                        # simplex spanned by the one-hot vectors the network was trained on
    init: str = "noise"                 # "noise": N(0, c_std^2) (paper); "onehot": K restarts, one per
                                        # class one-hot, each plus the N(0, c_std^2) noise
    horizon: int = 0                    # steps of future prediction per step (0 = none)
    kernel: str = "auto"                # "numba": the single-trial kernel below (~7x faster than torch at
                                        # batch 1); "torch": batched; "auto": numba for one trial, else torch
    seed: int = 0
    c_step: str = "grad"                # "local": the released local C rule (needs regen "zero"; see
                                        # inference/reference.py), its error chain with rates alpha[0], alpha_h
    alpha_h: float = 0.05               # upper-layer posterior rate of the local rule (the released 0.05)

    def __post_init__(self):
        for name, kind in (("optimizer", Optimizer), ("regen", Regen), ("kernel", Kernel), ("param", Param),
                           ("init", Init), ("c_step", CStep)):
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

    @classmethod
    def paper(cls, **kw) -> "InferConfig":
        """The paper's rule exactly: plain gradient descent on raw C, alpha_c 2.5e-2, W 50, 15 iterations."""
        return cls(**{"optimizer": "sgd", "param": "raw", "regen": "zero", **kw})

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class StepResult:
    """What one control step gives (for one trial)."""
    t: int
    C: np.ndarray                       # (K,)
    top: list[int]                      # class indices, best first (all K)
    labels: list[str]                   # the same as class names
    scores: np.ndarray                  # softmax(C) in `top` order (a display aid, not the confidence)
    mse: float                          # past-reconstruction MSE (scaled units): the confidence
    future: np.ndarray | None           # (horizon, 3) metres
    step_ms: float
    observed: np.ndarray | None = None  # (3,) metres: this step's observation (for live views)
    past: np.ndarray | None = None      # (L, 3) metres: the last past reconstruction over the window

    @property
    def top1(self) -> str:
        return self.labels[0]

    @property
    def top2(self) -> str:
        return self.labels[1] if len(self.labels) > 1 else self.labels[0]


@dataclass
class InferResult:
    """A batch of B trials observed for T steps."""
    C_history: np.ndarray               # (B, T, K) C of the best restart after every step
    mse_history: np.ndarray             # (B, T) its past-reconstruction MSE
    classes: list[str]
    config: InferConfig
    wall_s: float
    step_ms: np.ndarray                 # (T,) wall time of each step for the whole batch
    window_steps: int = 0               # network steps evaluated (forward+backward), all trials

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
