"""Training defaults chosen from the data: what a bare `cernet train` (and a bare ``train(ds)``) uses.

``training.config.resolve`` calls ``auto_recipe(ds)`` once per run and applies each value only to
an option left on auto (None); the rate and schedules give way to epochs given; the values used
go into run.json with the rest of the config.

The rule (`cernet train --help` states it; what it gives, measured: docs/evaluation.md "Memory
fidelity and defaults from the data"; how it was reached, recipe by recipe, with each command:
bench/results/training_recipe.md):

* **Model**: one take per class: C (single-large, 300 units, tanh): per epoch it learns faster and
  costs less than the multi-layer presets at the lengths a user waits for.  Several takes of a
  class: one layer of 100 units (C's tau 10 and alpha 1e-2, tanh, ``NETWORK``): per epoch it
  reaches C's memory fidelity at less cost, so more epochs fit the same wait; a preset or --nodes
  given replaces it whole.
* **One take per class** (the built-in alphabet, a first recording): lr 1.5e-2 constant, 2,000
  epochs — the demo's recipe.
* **Several takes of a class**: the network also learns one class vector per take
  (``take_codes``, centred on the class's one-hot: training/take_codes.py), so it can regenerate
  each take and not only their mean (the checkpoint keeps them: recognition uses them as its
  per-take hypotheses); the posterior feedback falls to 0 at half the epochs (``alpha_decay_at``
  0.5: the second half trains the open-loop regeneration that recognition uses); half the loss
  weights the first steps most (``prefix_loss`` with ``prefix_share`` 0.5: the mean over every
  prefix length of that prefix's mean error, as recognition scores prefixes; the other half is
  Eq. 7's mean over steps, for the regeneration of the whole take).
  An epoch costs takes x steps, so epochs fall with the set's size (``TAKE_STEP_BUDGET``): while
  that leaves at least ``FULL_BATCH_STEPS`` epochs, each epoch is one full-batch Adam step at lr
  1.5e-2 held until the feedback is 0 and then lowered along a cosine to 0 (``hold``).  The loss
  still blows up now and then at the full rate, and the run then goes back to its best weights,
  take codes and Adam moments at half the step (``recover``, training/recovery.py).  A larger set
  would get too few full-batch steps, so it trains in mini-batches of ``BATCH`` takes (several
  Adam steps an epoch, ``BATCH_STEP_BUDGET``; an epoch's loss is its batches' mean, with no pass
  over the whole set of its own), ``hold``, ``prefix_share`` 0.5, at ``MINI_BATCH`` (lr 2e-2, the
  feedback at 0 from a quarter of the epochs: three quarters of them train the open-loop
  regeneration).  ``--epochs-scale K`` (training.config.resolve) multiplies these epochs, the
  rest as it is.

Only options the user did not set take these values; no value depends on anything but the
data's size (classes, takes per class, steps, dimensions).  Pure: no torch.
"""

from __future__ import annotations

from collections import Counter

PRESET = "C"  # one take per class: the paper's single-large (300 units)
NETWORK = {"nodes": [100], "tau": [10.0], "alpha": [1e-2]}  # several takes: one layer of 100 (C's tau and alpha)
ONE_TAKE = {"lr": 1.5e-2, "schedule": "constant", "epochs": 2000}
# the budgets: a wait of ~13-15 min on one core for one layer of 100 units (bench/results/training_recipe.md
# "A smaller network, more epochs")
TAKE_STEP_BUDGET = 12000 * 78 * 100  # take-steps x epochs of a full-batch run: PbDlib 3-shot (78 takes of 100 steps) 12,000
FULL_BATCH_STEPS = 9000  # fewer full-batch epochs (= Adam steps) than this in the budget: mini-batches
BATCH = 39  # takes per mini-batch (PbDlib 5-shot: 4 Adam steps an epoch)
BATCH_STEP_BUDGET = 5500 * 130 * 100  # take-steps x epochs of a mini-batch run: PbDlib 5-shot (130 takes) 5,500
# the mini-batches' rate and feedback schedule; full batches keep 1.5e-2 and half (bench/results/training_recipe.md
# "Batches of 39, a higher rate, an earlier open loop")
MINI_BATCH = {"lr": 2e-2, "alpha_decay_at": 0.25}
MAX_EPOCHS = 12000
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
    """Train option values chosen from the size of ``ds`` (module docstring): keys among preset
    (one take a class) or nodes, tau and alpha (several), epochs, lr, schedule, activation, alpha_decay_at,
    take_codes, prefix_loss, prefix_share and batch: the names of the train options they set."""
    n = data_size(ds)
    if n["max_takes"] <= 1:
        return {"preset": PRESET, "activation": "tanh", **ONE_TAKE}
    size = max(1, n["takes"] * n["steps"])
    several = {
        **NETWORK,
        "activation": "tanh",
        "lr": 1.5e-2,
        "alpha_decay_at": 0.5,
        "schedule": "hold",
        "take_codes": True,
        "prefix_loss": True,
        "prefix_share": PREFIX_SHARE,
    }
    full = TAKE_STEP_BUDGET // size
    if full >= FULL_BATCH_STEPS:
        return {**several, "epochs": int(min(MAX_EPOCHS, round(full, -2)))}
    epochs = int(min(MAX_EPOCHS, max(MIN_BATCH_EPOCHS, round(BATCH_STEP_BUDGET // size, -2))))
    return {**several, **MINI_BATCH, "batch": BATCH, "epochs": epochs}


def describe(ds, recipe: dict) -> str:
    """One line: the data's size and what was chosen from it."""
    n = data_size(ds)
    shown = ", ".join(f"{k} {v:,}" if isinstance(v, int) and not isinstance(v, bool) else f"{k} {v}" for k, v in recipe.items())
    return (
        f"chosen from the data ({n['classes']} classes, {n['takes']} takes, up to {n['max_takes']} a class, "
        f"{n['steps']} steps): {shown}"
    )


def epochs_reason(ds) -> str:
    """Why ``auto_recipe(ds)`` trains that many epochs, in one phrase (the module docstring's rule)."""
    n = data_size(ds)
    epochs = auto_recipe(ds)["epochs"]
    if n["max_takes"] <= 1:
        return f"{epochs:,} epochs: one take a class, the demo's recipe"
    size = max(1, n["takes"] * n["steps"])
    shape = f"{n['takes']} takes x {n['steps']} steps"
    full = TAKE_STEP_BUDGET // size
    if full >= FULL_BATCH_STEPS:
        bound = f" = {round(full, -2):,}, capped at {MAX_EPOCHS:,}" if round(full, -2) > MAX_EPOCHS else ", rounded to 100"
        return f"{epochs:,} full-batch epochs: {TAKE_STEP_BUDGET / 1e6:.1f}M take-steps / ({shape}){bound}"
    return (
        f"{epochs:,} epochs of mini-batches of {BATCH}: {BATCH_STEP_BUDGET / 1e6:.1f}M take-steps / ({shape}), "
        f"rounded to 100, {MIN_BATCH_EPOCHS:,} to {MAX_EPOCHS:,}"
    )
