"""Training defaults chosen from the data: what a bare `cernet train` (and a bare ``train(ds)``) uses.

``training.config.resolve`` calls ``auto_recipe(ds)`` once per run and applies each value only to
an option left on auto (None); the rate and schedules give way to epochs given; the values used
go into run.json with the rest of the config.

The rule (measured in docs/evaluation.md "Defaults from the data"; `cernet train --help` states it):

* **Model**: C (single-large, 300 units, tanh) for every size: per epoch it learns faster and costs
  less than the multi-layer presets at the lengths a user waits for.
* **One take per class** (the built-in alphabet, a first recording): lr 1.5e-2 constant, 2,000
  epochs — the demo's recipe (built-in: closed-loop DTW 0.213 x1e-1, 26/26 letters read, ~90 s idle).
* **Several takes of a class**: the network also learns one class vector per take
  (``take_codes``, centred on the class's one-hot: training/take_codes.py), so it can regenerate
  each take and not only their mean (the checkpoint keeps them: recognition uses them as its
  per-take hypotheses); the posterior feedback falls to 0 at half the epochs (``alpha_decay``
  0.5: the second half trains the open-loop regeneration that recognition uses); the rate stays
  at 1.5e-2: some 800 epochs into the open-loop half the loss blows up (PbDlib 3-shot, two runs:
  at epoch ~1,950 of 3,000 and ~1,800 of 2,000), and best-so-far keeps the weights and take codes
  from before it; a cosine rate does not blow up but recognised worse on the same data (Top-1 at
  25/50 % observed 0.70 / 0.94 against 0.73 / 0.97, one seed each: docs/evaluation.md); epochs
  fall with the number of takes so that one run stays near the same CPU budget
  (``TAKE_STEP_BUDGET`` take-steps x epochs, at least ``MIN_EPOCHS``, at most ``MAX_EPOCHS``):
  PbDlib 3-shot 2,000 epochs (745 s on one core of the 2-core machine at load 2-4), 5-shot 1,200.

Only options the user did not set take these values; no value depends on anything but the
data's size (classes, takes per class, steps, dimensions).  Pure: no torch.
"""

from __future__ import annotations

from collections import Counter

PRESET = "C"
ONE_TAKE = {"lr": 1.5e-2, "schedule": "constant", "epochs": 2000}
TAKE_STEP_BUDGET = 2000 * 78 * 100  # take-steps x epochs of a run: PbDlib 3-shot (78 takes of 100 steps) 2,000
MIN_EPOCHS, MAX_EPOCHS = 1000, 4000


def data_size(ds) -> dict[str, int]:
    """classes, takes, most takes of one class, steps and dimensions of a dataset."""
    counts = Counter(ds.labels)
    return {
        "classes": len(counts),
        "takes": len(ds.labels),
        "max_takes": max(counts.values()),
        "steps": int(ds.steps),
        "dims": int(ds.trajectories.shape[-1]),
    }


def auto_recipe(ds) -> dict[str, object]:
    """Train option values chosen from the size of ``ds`` (module docstring): keys among preset,
    epochs, lr, schedule, activation, alpha_decay (the bptt rule's alpha_decay_at) and take_codes."""
    n = data_size(ds)
    if n["max_takes"] <= 1:
        return {"preset": PRESET, "activation": "tanh", **ONE_TAKE}
    epochs = TAKE_STEP_BUDGET // max(1, n["takes"] * n["steps"])
    epochs = int(min(MAX_EPOCHS, max(MIN_EPOCHS, round(epochs, -2))))
    return {
        "preset": PRESET,
        "activation": "tanh",
        "lr": 1.5e-2,
        "schedule": "constant",
        "epochs": epochs,
        "alpha_decay": 0.5,
        "take_codes": True,
    }


def describe(ds, recipe: dict) -> str:
    """One line: the data's size and what was chosen from it."""
    n = data_size(ds)
    shown = ", ".join(f"{k} {v:,}" if isinstance(v, int) and not isinstance(v, bool) else f"{k} {v}" for k, v in recipe.items())
    return (
        f"chosen from the data ({n['classes']} classes, {n['takes']} takes, up to {n['max_takes']} a class, "
        f"{n['steps']} steps): {shown}"
    )
