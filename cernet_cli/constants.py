"""Protocol constants and the paper's numbers, in one place (paper = Sawada, Pitti, Quoy, CERNet).

Everything the tool uses as a default and everything it compares itself against lives here, so
that a reader can check the project against the paper in one file.
"""

from __future__ import annotations

from dataclasses import dataclass

# --- recording / control protocol (paper Sec. 4.1) -------------------------------------------
CONTROL_HZ = 20.0  # the robot loop and the recordings run at 20 Hz
DT = 1.0 / CONTROL_HZ  # 0.05 s per step
STEPS_PER_LETTER = 100  # 100 time steps per letter, held still after the letter ends
MAX_STEPS = 100_000  # the most steps per letter cernet trains, loads, generates or imports
MIN_TAKE_EXTENT = 0.01  # m: a recorded take spanning less than this on every axis drew nothing (refused)
N_CLASSES = 26  # letters a-z
LETTERS = "abcdefghijklmnopqrstuvwxyz"
OUTPUT_DIM = 3  # xyz of the end effector, metres, robot base frame
FRAME = "torso"  # Reachy 2021 base frame (x forward, y left, z up)
TABLE_Z = -0.40  # the table in the Reachy recordings is near z = -0.40 m

# --- data scaling used by the authors' code: one global min/max over all axes -> [-0.9, 0.9] ---
SCALE_RANGE = 0.9

# --- training (paper Sec. 3, Eq. 7-9) ----------------------------------------------------------
EPOCHS = 10_000
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-6
GRAD_CLIP = 1.0
SEEDS = 10
# The paper gives no learning rate.  3e-3 is what we use (our calibration and sweep,
# README "Training"); it is an option of `cernet train`.
LEARNING_RATE = 3e-3

# --- inference by past reconstruction (paper Sec. 3, Eq. 10; Sec. 4.4) -------------------------
ALPHA_C = 2.5e-2
WINDOW = 50
N_ITER = 15
C_INIT_STD = 0.1

# --- perturbation (paper Sec. 4.3) ---------------------------------------------------------------
PERTURB_START = 40
PERTURB_END = 45  # inclusive: steps 40..45

# --- safety ------------------------------------------------------------------------------------
# The authors' robot loop aborts if any coordinate leaves [-0.8, 0.8] m; we clip to a box around
# the table workspace instead and abort only on a backend error.
WORKSPACE_ABORT = 0.8


@dataclass(frozen=True)
class Preset:
    id: str
    name: str
    nodes: tuple[int, ...]  # bottom -> top
    tau: tuple[float, ...]
    alpha: tuple[float, ...]
    paper_params: str  # as printed in Table I


PRESETS: dict[str, Preset] = {
    p.id: p
    for p in [
        Preset("A", "single-mini", (50,), (10.0,), (1e-2,), "3.9k"),
        Preset("B", "single-standard", (150,), (10.0,), (1e-2,), "22.9k"),
        Preset("C", "single-large", (300,), (10.0,), (1e-2,), "90.9k"),
        Preset("D", "multi-mini", (50, 15, 7), (10.0, 20.0, 40.0), (1e-2, 5e-4, 5e-6), "4.6k"),
        Preset("E", "multi-standard", (120, 40, 20), (10.0, 20.0, 40.0), (1e-2, 5e-4, 5e-6), "22.9k"),
        Preset("F", "multi-large", (250, 70, 20), (10.0, 20.0, 40.0), (1e-2, 5e-4, 5e-6), "90.9k"),
    ]
}
SINGLE_VS_MULTI = [("A", "D"), ("B", "E"), ("C", "F")]  # same size, single vs multi

# --- the paper's results (mean, sd) ------------------------------------------------------------
# Table II: minimum training loss (x1e-3); the paper does not state the loss normalisation.
PAPER_MIN_LOSS_E3 = {
    "A": (7.51, 0.81),
    "B": (4.60, 0.91),
    "C": (3.66, 0.55),
    "D": (4.53, 2.59),
    "E": (0.90, 0.54),
    "F": (0.26, 0.10),
}
# Table III: DTW (x1e-1), dtaidistance per axis in metres, averaged over 26 letters x 3 axes.
PAPER_DTW_SIM_E1 = {
    "A": (1.70, 0.84),
    "B": (1.23, 0.78),
    "C": (1.03, 0.70),
    "D": (1.07, 0.73),
    "E": (0.44, 0.28),
    "F": (0.25, 0.11),
}
PAPER_DTW_ROBOT_E1 = {"B": (1.90, 0.87), "C": (2.32, 1.52), "E": (1.13, 0.48), "F": (0.95, 0.39)}
# Sec. 4.4 recognition (Reachy, model F, 26 letters x 10 trials)
PAPER_TOP1 = 0.68
PAPER_TOP2 = 0.81
PAPER_MWU = {"top1_vs_top2": (1723, 0.00019), "top1_vs_incorrect": (2038, 1e-8), "top2_vs_incorrect": (None, 0.060)}
PAPER_STEP_MS = 130.0  # inference time per step on the paper's machine
# the paper's DTW nearest neighbour on PbDlib letters at 25/50/75 % observed
DTW_NN_PBDLIB_TOP1 = {0.25: 0.69, 0.50: 0.92, 0.75: 0.99}


def get_preset(key: str) -> Preset:
    """A preset by letter (``F``) or by name (``multi-large``), case-insensitive."""
    k = key.strip()
    if k.upper() in PRESETS:
        return PRESETS[k.upper()]
    for p in PRESETS.values():
        if p.name == k.lower():
            return p
    names = ", ".join(f"{p.id}={p.name}" for p in PRESETS.values())
    raise ValueError(f"unknown preset {key!r}; choose one of {names}")
