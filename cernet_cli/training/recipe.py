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
  0.5: the second half trains the open-loop regeneration that recognition uses); half the loss
  weights the first steps most (``prefix_loss`` with ``prefix_share`` 0.5: the mean over every
  prefix length of that prefix's mean error, as recognition scores prefixes; the other half is
  Eq. 7's mean over steps, for the regeneration of the whole take).
  An epoch costs takes x steps, so epochs fall with the set's size (``TAKE_STEP_BUDGET``): while
  that leaves at least ``FULL_BATCH_STEPS`` epochs, each epoch is one full-batch Adam step at lr
  1.5e-2 held until the feedback is 0 and then lowered along a cosine to 0 (``hold``): PbDlib
  3-shot 4,000 epochs, 550-630 s on one core at load ~2.  Over 3-shot seeds
  0 / 1 / 2 (docs/evaluation.md "Half the loss on prefixes, twice the epochs"): Top-1 at 25 %
  observed 0.78 / 0.78 / 0.77, memory fidelity 0.83 / 0.97 / 0.84; the previous recipe (constant
  rate, 2,000 epochs, the prefix loss alone) 0.76 / 0.76 / 0.81 and 1.56 / 1.79 / 1.40; the plain
  loss alone at this length 0.78 / 0.72 / 0.78 and 0.85 / 0.94 / 0.85.  The loss still blows up now and then at the full rate, and the
  run then goes back to its best weights, take codes and Adam moments at half the step
  (``recover``, training/recovery.py).  A larger set would get too few full-batch steps (under
  ``FULL_BATCH_STEPS``: 5-shot's 2,400 full-batch epochs left fidelity 1.24, above the 0.95 of a
  memory of each class's mean take), so it trains in mini-batches of ``BATCH`` takes (several
  Adam steps an epoch, ``BATCH_STEP_BUDGET``; an epoch's loss is its batches' mean, with no pass
  over the whole set of its own), ``hold``, ``prefix_share`` 0.5: PbDlib 5-shot 1,700 epochs
  (8,500 Adam steps), 10-shot 800.  Over seeds 0 / 1 (docs/evaluation.md "The epoch's loss from
  its own batches"): 5-shot Top-1 at 25 % 0.77 / 0.80, fidelity 0.75 / 0.85, AUROC at 25 %
  0.90 / 0.81, 581-598 s, against 1,200 epochs with the whole-set pass 0.76 / 0.76, 0.83 / 1.01,
  0.90 / 0.84, 522-547 s (full batch 2,400: 0.77 / 0.74, 1.24 / 1.23, 0.83 / 0.81); 10-shot seed 0 0.84 at
  25 % and fidelity 0.98, against 600 epochs' 0.83 and 1.09.
  Measured in docs/evaluation.md.  ``--epochs-scale K`` (training.config.resolve) multiplies these
  epochs, the rest as it is: PbDlib 3-shot fidelity 0.83 / 0.55 / 0.50 / 0.31 at 1 / 2 / 2.5 / 4.

Only options the user did not set take these values; no value depends on anything but the
data's size (classes, takes per class, steps, dimensions).  Pure: no torch.
"""

from __future__ import annotations

from collections import Counter

PRESET = "C"
ONE_TAKE = {"lr": 1.5e-2, "schedule": "constant", "epochs": 2000}
TAKE_STEP_BUDGET = 4000 * 78 * 100  # take-steps x epochs of a full-batch run: PbDlib 3-shot (78 takes of 100 steps) 4,000
FULL_BATCH_STEPS = 3000  # fewer full-batch epochs (= Adam steps) than this in the budget: mini-batches
BATCH = 26  # takes per mini-batch
BATCH_STEP_BUDGET = 1700 * 130 * 100  # take-steps x epochs of a mini-batch run: PbDlib 5-shot (130 takes) 1,700
# (a mini-batch take-step costs ~1.5x a full-batch one on one core: about the full-batch run's time;
# 1,200 epochs until an epoch stopped taking a whole-set pass for its loss, 1.42x faster: bench/minibatch_epoch.py)
MAX_EPOCHS = 4000
PREFIX_SHARE = 0.5  # half the loss on prefixes, half Eq. 7's mean
MIN_BATCH_EPOCHS = 300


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
    epochs, lr, schedule, activation, alpha_decay (the bptt rule's alpha_decay_at), take_codes,
    prefix_loss, prefix_share and batch."""
    n = data_size(ds)
    if n["max_takes"] <= 1:
        return {"preset": PRESET, "activation": "tanh", **ONE_TAKE}
    size = max(1, n["takes"] * n["steps"])
    several = {
        "preset": PRESET,
        "activation": "tanh",
        "lr": 1.5e-2,
        "alpha_decay": 0.5,
        "schedule": "hold",
        "take_codes": True,
        "prefix_loss": True,
        "prefix_share": PREFIX_SHARE,
    }
    full = TAKE_STEP_BUDGET // size
    if full >= FULL_BATCH_STEPS:
        return {**several, "epochs": int(min(MAX_EPOCHS, round(full, -2)))}
    epochs = int(min(MAX_EPOCHS, max(MIN_BATCH_EPOCHS, round(BATCH_STEP_BUDGET // size, -2))))
    return {**several, "batch": BATCH, "epochs": epochs}


def describe(ds, recipe: dict) -> str:
    """One line: the data's size and what was chosen from it."""
    n = data_size(ds)
    shown = ", ".join(f"{k} {v:,}" if isinstance(v, int) and not isinstance(v, bool) else f"{k} {v}" for k, v in recipe.items())
    return (
        f"chosen from the data ({n['classes']} classes, {n['takes']} takes, up to {n['max_takes']} a class, "
        f"{n['steps']} steps): {shown}"
    )
