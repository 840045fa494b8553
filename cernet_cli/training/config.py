"""The training configuration: one typed declaration per train option, for every surface.

    cfg = TrainConfig(data="letters.npz", preset="F", seeds=10, epochs=10_000,
                      rule=BPTTConfig(lr=3e-3, schedule="cosine", warmup=100))
    res = train(cfg, out="runs/F")                       # cernet_cli.training.loop.train

Each field of ``TrainConfig`` and of its rule (``BPTTConfig`` | ``ReleaseConfig``) carries an
``TrainOption`` (its type, range, choices, help text).  Everything else is derived from them:

  ``cernet train``'s options      cli/train.py builds its signature from ``cli_options()``
  ``cernet sweep``'s grid keys    training/sweep.py: every field marked ``sweep`` is an axis
  the values' ranges              ``coerce``/``validate`` here: the CLI, the sweep grid and the API
                                  refuse the same values with the same one-line message
  auto defaults                   None = "auto": ``resolve(cfg, ds)`` fills them in ONE place,
                                  from ``training.recipe.auto_recipe(ds)`` (defaults chosen from
                                  the data), for the options the user did not set
  the resume check and run.json   the resolved config (``to_dict()``) is saved with the run and
                                  ``from_dict`` reloads it for ``cernet train --resume``

No torch here: ``import cernet_cli.cli`` reads this module to build ``--help``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, ClassVar

from cernet_cli import constants as K
from cernet_cli.training.schedules import KINDS as SCHEDULES

# ranges of the counts: far above the paper's protocol (10 seeds x 10,000 epochs), low enough that
# the per-epoch loss history (epochs x seeds float32) and the augmented set fit in memory
MAX_EPOCHS = 1_000_000
MAX_SEEDS = 100
MAX_COPIES = 100
MAX_LR = 10.0

KERNELS = ("auto", "numba", "torch")

# the recipe's training settings, tuned for its own epochs: with epochs given (--epochs, --paper, an
# API call with epochs=) they give way and the run trains as before the recipe (training/recipe.py)
WITH_EPOCHS = ("lr", "schedule", "warmup", "alpha_decay_at", "take_codes", "batch", "prefix_loss", "prefix_share")

# --paper: the paper's protocol, for the options not given (the learning rate: bptt's)
PAPER = {"preset": "F", "seeds": K.SEEDS, "epochs": K.EPOCHS, "lr": K.LEARNING_RATE}


@dataclass(frozen=True)
class TrainOption:
    """What one train option is: its type, its range, and where it appears.

    ``kind``: int | float | bool | str | ints | floats (a list, e.g. '120,40,20') | level (an
    augmentation level name or a number).  ``lo``/``hi`` inclusive unless ``open_lo``;
    ``none``: None is a value (auto, or off: ``none_means`` says which); ``auto``: what an auto
    option trains with when the data's recipe does not set it (``resolve``).
    """

    kind: str
    help: str
    label: str = ""  # the name in messages ("learning rate")
    lo: float | None = None
    hi: float | None = None
    open_lo: bool = False
    choices: tuple[str, ...] = ()
    none: bool = False
    none_means: str = "auto"
    cli: bool = True  # an option of `cernet train`
    sweep: bool = True  # an axis of `cernet sweep`
    flag: str | None = None  # the CLI spelling when not --field-name ("--alpha-x-decay/--no-alpha-x-decay")
    short: str | None = None
    on_off: tuple | None = None  # an on/off switch for a value: (value when on, value when off)
    auto: Any = None  # the value of an auto (None) option no recipe sets


def opt(default, kind: str, help: str, **kw) -> Any:
    o = TrainOption(kind, help, **kw)
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata={"opt": o})
    return field(default=default, metadata={"opt": o})


class ConfigError(ValueError):
    """A train option with a value it cannot have (a ValueError: the CLI says it in one line, exit 2)."""


def _label(name: str, o: TrainOption) -> str:
    return f"{o.label} ({name})" if o.label else name


def _num(name: str, o: TrainOption, v):
    label = _label(name, o)
    if isinstance(v, bool) or not isinstance(v, (int, float, str)):
        raise ConfigError(f"{label} must be a number, not {_show(v)}")
    if isinstance(v, str):
        try:
            v = float(v.strip())
        except ValueError:
            raise ConfigError(f"{label} must be a number, not {v!r}") from None
    if not math.isfinite(v):
        raise ConfigError(f"{label} must be a finite number, got {v}")
    if o.kind == "int":
        if float(v) != int(v):
            raise ConfigError(f"{label} must be a whole number, got {v:g}")
        v = int(v)
    else:
        v = float(v)
    if (o.lo is not None and (v < o.lo or (o.open_lo and v <= o.lo))) or (o.hi is not None and v > o.hi):
        raise ConfigError(f"{label} must be {_range(o)}, got {v:g}")
    return v


def _range(o: TrainOption) -> str:
    kind = "a whole number" if o.kind == "int" else "a finite number"
    lo = "" if o.lo is None else f"{'>' if o.open_lo else '>='} {_n(o.lo)}"
    hi = "" if o.hi is None else f"<= {_n(o.hi)}"
    return f"{kind} {' and '.join(x for x in (lo, hi) if x)}".strip()


def _n(x: float) -> str:
    return f"{int(x):,}" if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def _show(v) -> str:
    if isinstance(v, dict):
        return "a table"
    if isinstance(v, (list, tuple)):
        return "a list"
    return repr(v)


def coerce(name: str, o: TrainOption, v):
    """``v`` (from the API, a CLI string or a sweep grid) as option ``name``'s type, in range; ConfigError if not."""
    label = _label(name, o)
    if o.on_off and isinstance(v, bool):  # the switch (--clamp/--no-clamp, clamp=true in a grid): its value
        v = o.on_off[0 if v else 1]
    if v is None or (isinstance(v, str) and o.none and v.strip().lower() in ("none", "auto", "")):
        if o.none:
            return None
        raise ConfigError(f"{label} needs a value")
    if o.kind in ("int", "float"):
        return _num(name, o, v)
    if o.kind == "bool":
        if isinstance(v, bool):
            return v
        if isinstance(v, str) and v.strip().lower() in ("true", "false", "on", "off", "yes", "no"):
            return v.strip().lower() in ("true", "on", "yes")
        raise ConfigError(f"{label} must be true or false, not {_show(v)}")
    if o.kind in ("ints", "floats"):
        items = v
        if isinstance(v, str):
            items = [s for s in v.replace(":", ",").replace(" ", ",").split(",") if s]
        if not isinstance(items, (list, tuple)) or not items:
            raise ConfigError(f"{label} must be a list of numbers, e.g. '120,40,20', not {_show(v)}")
        one = TrainOption("int" if o.kind == "ints" else "float", o.help, o.label, o.lo, o.hi, o.open_lo)
        return [_num(name, one, x) for x in items]
    if o.kind == "level":  # an augmentation level: a name or a gain
        if isinstance(v, bool) or not isinstance(v, (str, int, float)):
            raise ConfigError(f"{label} must be a level name or a number, not {_show(v)}")
        from cernet_cli.data.augment import level_gain

        level_gain(v)
        return v
    if not isinstance(v, str):
        raise ConfigError(f"{label} must be text, not {_show(v)}")
    if o.choices:
        low = v.strip().lower()
        if low not in o.choices and renamed(name, value=low):
            raise ConfigError(renamed(name, value=low))
        if low not in o.choices:
            raise ConfigError(f"{label} must be one of {', '.join(o.choices)}, not {v!r}")
        return low
    return v


# --- the rules ------------------------------------------------------------------------------------
@dataclass
class BPTTConfig:
    """BPTT + Adam on Eq. 7 (training/rules/bptt.py), the paper's text."""

    lr: float | None = opt(
        None,
        "float",
        "Adam learning rate of --rule bptt. Default 3e-3, or 1e-2 for the bare "
        "default's 1,500 epochs; the release rule uses the released per-group rates.",
        label="learning rate",
        lo=0.0,
        open_lo=True,
        hi=MAX_LR,
        none=True,
        auto=K.LEARNING_RATE,
    )
    truncate: int | None = opt(
        None,
        "int",
        "Truncated BPTT: no gradient crosses chunks of this many steps (1 = local in time). Default: full BPTT, as the paper.",
        lo=1,
        hi=100_000,
        none=True,
        none_means="full BPTT",
    )
    schedule: str | None = opt(
        None,
        "str",
        "bptt: learning-rate schedule: constant (--lr every epoch), cosine (linear "
        "warm-up over --warmup epochs, then cosine to 0) or onecycle (--lr/25 rising to --lr over "
        "--warmup epochs, default 30%, then cosine to --lr*1e-4) or hold (--lr until the feedback "
        "reaches 0 at --alpha-decay-at, half the epochs without it, then cosine to 0). Default: constant.",
        choices=SCHEDULES,
        none=True,
        auto="constant",
    )
    warmup: int | None = opt(
        None, "int", "bptt: warm-up epochs of the cosine / onecycle schedules. Default 0.", lo=0, hi=MAX_EPOCHS, none=True, auto=0
    )
    alpha_decay_at: float | None = opt(
        None,
        "float",
        "bptt: the released code's feedback schedule: every alpha falls "
        "linearly to 0 at this fraction of the epochs (it used 0.8). Default: constant "
        "alpha.",
        lo=0.0,
        hi=1.0,
        none=True,
    )
    take_codes: bool | None = opt(
        None,
        "bool",
        "bptt: also learn one class vector per take, centred on its class's "
        "one-hot (training/take_codes.py). Default: on when a class has several takes "
        "(the data's recipe).",
        flag="--take-codes/--no-take-codes",
        none=True,
        auto=False,
    )
    batch: int | None = opt(
        None,
        "int",
        "bptt: takes per gradient step: each epoch visits every take once in mini-batches of this "
        "many, in a fresh seeded order (an epoch is then several Adam steps; its loss is the mean of "
        "its batches' losses, and best-so-far keeps the weights it started from). Default: every "
        "take in one step (full batch).",
        lo=1,
        hi=1_000_000,
        none=True,
        none_means="full batch",
    )
    prefix_loss: bool | None = opt(
        None,
        "bool",
        "bptt: weight step t of the loss by the mean of 1/n over the prefix lengths n > t, i.e. "
        "the mean over every prefix length of that prefix's mean error (recognition scores "
        "prefixes, so the first steps count most). Default: off (every step alike, Eq. 7's mean).",
        flag="--prefix-loss/--no-prefix-loss",
        none=True,
        auto=False,
    )
    prefix_share: float | None = opt(
        None,
        "float",
        "bptt, with --prefix-loss: the share of the loss that is the prefix loss, the rest Eq. 7's "
        "mean over steps (0.5: half each). Default 1 (the prefix loss alone).",
        lo=0.0,
        hi=1.0,
        none=True,
        auto=1.0,
    )
    recover: bool = opt(
        True,
        "bool",
        "bptt: a seed whose loss stays over 10x its best for 25 epochs (at once when it is not "
        "finite) goes back to its best epoch's weights and Adam moments and takes half-size steps "
        "from then on, at most 4 times (training/recovery.py). --no-recover: best-so-far alone.",
        flag="--recover/--no-recover",
    )
    autograd: bool = opt(
        False, "bool", "Gradients by torch autograd instead of the hand-written BPTT (a check).", cli=False, sweep=False
    )

    name = "bptt"
    run_defaults: ClassVar[dict] = {}  # the run's auto options this rule trains with when nothing sets them

    def check(self) -> None:
        if self.truncate is not None and self.autograd:
            raise ConfigError("truncate is implemented in the hand-written BPTT only (autograd=False)")
        if self.take_codes and self.autograd:
            raise ConfigError("take_codes is implemented in the hand-written BPTT only (autograd=False)")
        if self.batch is not None and self.autograd:
            raise ConfigError("batch is implemented in the hand-written BPTT only (autograd=False)")
        if self.prefix_loss and self.autograd:
            raise ConfigError("prefix_loss is implemented in the hand-written BPTT only (autograd=False)")


@dataclass
class ReleaseConfig:
    """The authors' released regime (training/rules/release.py); each field that departs from the
    paper's text is an ablation switch, and the defaults reproduce the release."""

    learn_upper_recurrent: bool = opt(
        False,
        "bool",
        "release: also learn the upper layers' W_r (the released code never does: their stored posterior is zero).",
        flag="--learn-upper-recurrent",
    )
    alpha_x_decay: bool = opt(
        True,
        "bool",
        "release: alpha_x falls linearly from 0.01 to 0 at 80 % of the epochs "
        "(epoch 8,000 of 10,000), as released; --no-alpha-x-decay keeps it.",
        flag="--alpha-x-decay/--no-alpha-x-decay",
    )
    decay_end: float = opt(
        0.8, "float", "release: the fraction of the epochs at which alpha_x reaches 0.", lo=0.0, open_lo=True, hi=1.0, cli=False
    )
    init: str = opt(
        "release",
        "str",
        "release: weights N(0,1)/(10 rows), biases N(0,1)/100 (the released init) | "
        "default: the model's own uniform init (as bptt).",
        choices=("release", "default"),
    )
    mean_deltas: bool = opt(
        False,
        "bool",
        "release: average the local deltas over the T x letters samples instead of summing them (released: summed).",
        flag="--mean-deltas",
    )
    keep: str = opt(
        "last",
        "str",
        "Weights kept: best (lowest-loss epoch; bptt's only choice) | last (the last "
        "epoch's; the released code, default of release).",
        choices=("last", "best"),
    )
    clamp: float | None = opt(
        2.0,
        "float",
        "release: clamp the bottom posterior to [-2, 2] (released).",
        lo=0.0,
        open_lo=True,
        hi=1e6,
        none=True,
        none_means="no clamp",
        flag="--clamp/--no-clamp",
        on_off=(2.0, None),
    )
    alpha_x: float | None = opt(
        None,
        "float",
        "release: the bottom posterior rate (default: the model's alpha[0]).",
        lo=0.0,
        hi=1e3,
        none=True,
        cli=False,
    )
    alpha_h: float = opt(
        0.05,
        "float",
        "release: posterior rate of every upper layer (released 0.05; the paper's presets: 5e-4, 5e-6).",
        lo=0.0,
        hi=1e3,
        flag="--alpha-h",
    )
    lr_out: float = opt(0.01, "float", "release: learning rate of W_o, b_o.", lo=0.0, open_lo=True, hi=MAX_LR, cli=False)
    lr_c: float = opt(0.005, "float", "release: learning rate of W_c.", lo=0.0, open_lo=True, hi=MAX_LR, cli=False)
    lr_hidden: list[float] | None = opt(
        None,
        "floats",
        "release: learning rates per layer bottom -> top (default the released ones).",
        lo=0.0,
        open_lo=True,
        hi=MAX_LR,
        none=True,
        cli=False,
    )
    clip: float = opt(
        1.0, "float", "release: L2 norm the deltas of one network are clipped to.", lo=0.0, open_lo=True, hi=1e6, cli=False
    )

    name = "release"
    run_defaults: ClassVar[dict] = {"activation": "leaky_relu"}  # the released code's activation

    def __post_init__(self):
        for f in fields(self):  # the release's own errors, as before (ReferenceConfig(init="x"))
            setattr(self, f.name, coerce(f.name, f.metadata["opt"], getattr(self, f.name)))

    def check(self) -> None:
        return None

    def to_dict(self) -> dict:
        return asdict(self)


RULES = {"bptt": BPTTConfig, "release": ReleaseConfig}

# Old spellings a user can still type (an API keyword, a --set / grid key, a config-file key, a
# value): each is refused with one line naming the new one (``renamed``), never taken.
RENAMED_KEYS = {"seed_offset": "first_seed"}
RENAMED_KEYS_OF_RULE = {  # alpha_decay was both bptt's fraction and the release's on/off switch
    "bptt": {"alpha_decay": "alpha_decay_at"},
    "release": {"alpha_decay": "alpha_x_decay"},
}
RENAMED_VALUES = {("rule", "reference"): "release", ("init", "reference"): "release"}
# What files written before those names hold (run.json, resume.json, sweep.json, a seed's
# checkpoint config): read in today's names (``current_names``), so that older runs read and resume.
STORED_RELEASE = "reference"  # the release rule's name, its settings block's key, its init's name


def renamed(key: str, rule: str | None = None, value=None) -> str | None:
    """The one-line refusal of an old spelling: option ``key`` (of ``rule``; None: either) or its
    ``value``; None when neither is old."""
    if value is not None and isinstance(value, str) and (key, value.strip().lower()) in RENAMED_VALUES:
        return f"{key} {value.strip()!r} is now {RENAMED_VALUES[key, value.strip().lower()]!r}"
    if key in RENAMED_KEYS:
        return f"{key} is now {RENAMED_KEYS[key]}"
    new = {r: names[key] for r, names in RENAMED_KEYS_OF_RULE.items() if key in names and rule in (None, r)}
    if not new:
        return None
    if len(new) == 1:
        return f"{key} is now {next(iter(new.values()))}"
    return f"{key} is now {' or '.join(f'{n} (--rule {r})' for r, n in new.items())}"


def rule_name(rule: str) -> str:
    """The rule a user named ("bptt" | "release"); the old name of the release ("reference") is
    refused with one line naming the new one, as any other name."""
    r = str(rule).strip().lower()
    if r == STORED_RELEASE:
        raise ConfigError("rule 'reference' is now 'release' (--rule release)")
    if r not in RULES:
        raise ConfigError(f"rule must be bptt or release, not {rule!r}")
    return r


def stored_rule_name(rule) -> str:
    """A rule's name as a file holds it: files written before the release rule was named "release"
    hold "reference", read as "release"."""
    return "release" if str(rule).strip().lower() == STORED_RELEASE else rule_name(rule)


def current_names(doc):
    """A document an older cernet wrote (a run.json, its "config", a resume state's settings, a
    checkpoint's "training" block) in today's names: the release rule stored as "reference" (its
    name, its settings block's key and its init), its on/off switch ``alpha_decay`` (a bool; bptt's
    ``alpha_decay`` is a fraction) as ``alpha_x_decay``.  A current document comes back equal."""
    if isinstance(doc, list):
        return [current_names(v) for v in doc]
    if not isinstance(doc, dict):
        return doc
    out = {}
    for k, v in doc.items():
        if k in ("rule", "name", "init") and v == STORED_RELEASE:
            v = "release"
        elif k == STORED_RELEASE and isinstance(v, dict):
            k = "release"
        elif k == "alpha_decay" and isinstance(v, bool):
            k = "alpha_x_decay"
        out[k] = current_names(v)
    return out


# --- the run --------------------------------------------------------------------------------------
@dataclass
class TrainConfig:
    """One training run; None means auto (``resolve`` fills it from the data's recipe)."""

    data: Any = opt(
        "builtin",
        "str",
        "'builtin' (the built-in alphabet), a cernet .npz dataset, or a raw (K,T,3) .npy.",
        short="-d",
        sweep=False,
    )
    preset: str | None = opt(
        None, "str", "A-F or its name (F = multi-large). Default E, or F with --paper.", short="-p", none=True, auto="E"
    )
    nodes: list[int] | None = opt(
        None,
        "ints",
        "Custom layer sizes bottom->top, e.g. '120,40,20' (overrides the preset).",
        lo=1,
        hi=100_000,
        none=True,
        none_means="the preset's",
    )
    tau: list[float] | None = opt(
        None,
        "floats",
        "Custom time constants, e.g. '10,20,40'.",
        label="time constants",
        lo=1.0,
        hi=1e9,
        none=True,
        none_means="the preset's",
    )
    alpha: list[float] | None = opt(
        None,
        "floats",
        "Custom posterior rates, e.g. '1e-2,5e-4,5e-6'.",
        label="posterior rates",
        lo=0.0,
        hi=1e3,
        none=True,
        none_means="the preset's",
    )
    activation: str | None = opt(
        None,
        "str",
        "tanh (the paper; default of bptt) or leaky_relu (the released code; default of release).",
        choices=("tanh", "leaky_relu"),
        none=True,
        auto="tanh",
    )
    seeds: int | list[int] | None = opt(
        None, "int", "Seeds trained side by side. Default 1, or 10 with --paper.", lo=1, hi=MAX_SEEDS, none=True, auto=1
    )
    first_seed: int = opt(
        0,
        "int",
        "Seed of the first network; seeds are first_seed, first_seed+1, ...",
        lo=0,
        hi=2**31 - 1,
    )
    epochs: int | None = opt(
        None, "int", "Training epochs. Default 1,500, or 10,000 with --paper.", lo=1, hi=MAX_EPOCHS, none=True, auto=1500
    )
    epochs_scale: float = opt(
        1.0,
        "float",
        "Train the recipe this many times longer: the epochs chosen from the data times this, with the "
        "recipe's rate and schedules (fractions of the epochs). A more faithful memory of each take for "
        "more time (measured: docs/evaluation.md 'Memory fidelity and defaults from the data'). Not with "
        "--epochs or --paper.",
        lo=0.0,
        open_lo=True,
        hi=100.0,
        sweep=False,  # a sweep states its epochs
    )
    augment: str | float | None = opt(
        None,
        "level",
        "Train on seeded augmented copies too: none|low|human|high or a "
        "gain on 'human' (time warp, scale, rotation about the vertical, offset, jitter; "
        "bounds in docs/inference.md).",
        none=True,
        none_means="no augmentation",
    )
    augment_copies: int = opt(4, "int", "Augmented copies of every demonstration (with --augment).", lo=1, hi=MAX_COPIES)
    augment_seed: int = opt(0, "int", "Seed of the augmentation (with --augment).", lo=0, hi=2**31 - 1)
    save_every: int | None = opt(
        500,
        "int",
        "Write the checkpoints and the resume state every N epochs (a kill loses at most N).",
        lo=1,
        hi=MAX_EPOCHS,
        none=True,
        none_means="only at the end",
        flag="--save-every",
        sweep=False,
    )
    device: str = opt("auto", "str", "cpu, cuda, mps or auto.", sweep=False, cli=False)
    threads: int | None = opt(
        None,
        "int",
        "torch threads (default: the policy of cernet_cli.compute).",
        lo=1,
        hi=4096,
        none=True,
        sweep=False,
        cli=False,
    )
    dtype: str = opt("float32", "str", "torch dtype of the weights.", choices=("float32", "float64"), cli=False, sweep=False)
    kernel: str = opt(
        "auto",
        "str",
        "What computes an epoch's gradients (bptt) or pass (release): numba (one compiled function "
        "an epoch and seed, the seeds on parallel threads: model/bptt_numba.py) or torch (torch's ops); "
        "the same numbers to float tolerance. Default auto: numba for float32 on the CPU, torch elsewhere.",
        choices=KERNELS,
        sweep=False,
    )
    rule: BPTTConfig | ReleaseConfig = field(default_factory=BPTTConfig)
    # set by ``resolve`` on the config it returns: every auto option filled for its data (not a field:
    # not saved; a copy made by ``dataclasses.replace`` is resolved again)
    resolved: ClassVar[bool] = False

    def validate(self) -> TrainConfig:
        """Every field coerced to its type and checked against its range (ConfigError, one line); returns self."""
        for f in fields(self):
            if f.name == "rule":
                continue
            v = getattr(self, f.name)
            if f.name == "seeds" and isinstance(v, (list, tuple)):
                seeds = [coerce("seeds", TrainOption("int", "", "seed", lo=0, hi=2**31 - 1), s) for s in v]
                if not seeds or len(seeds) > MAX_SEEDS or len(set(seeds)) != len(seeds):
                    raise ConfigError(f"seeds must be 1 to {MAX_SEEDS} different seeds, got {v}")
                self.seeds = seeds
                continue
            if f.name == "data" and not isinstance(v, str) and hasattr(v, "trajectories"):
                continue  # a Dataset object (the API)
            if f.name == "data" and hasattr(v, "__fspath__"):
                v = str(v)
            setattr(self, f.name, coerce(f.name, f.metadata["opt"], v))
        if not isinstance(self.rule, (BPTTConfig, ReleaseConfig)):
            raise ConfigError(f"rule must be a BPTTConfig or a ReleaseConfig, not {_show(self.rule)}")
        for f in fields(self.rule):
            setattr(self.rule, f.name, coerce(f.name, f.metadata["opt"], getattr(self.rule, f.name)))
        self.rule.check()
        if self.preset is not None:
            try:
                self.preset = K.get_preset(self.preset).id  # "Z": unknown preset, one line
            except ValueError as e:
                raise ConfigError(str(e)) from None
        lens = {len(x) for x in (self.nodes, self.tau, self.alpha) if x is not None}
        if self.nodes is not None and len(lens) > 1:
            raise ConfigError(f"nodes, tau and alpha need one value per layer, got {self.nodes}, {self.tau}, {self.alpha}")
        return self

    @property
    def rule_name(self) -> str:
        return self.rule.name

    def seed_list(self) -> list[int]:
        s = self.seeds if self.seeds is not None else 1
        return list(s) if isinstance(s, (list, tuple)) else list(range(self.first_seed, self.first_seed + int(s)))

    def to_dict(self) -> dict:
        """The config as run.json and resume.json hold it (the rule as a dict with its name)."""
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "rule"}
        if not isinstance(d["data"], str):
            d["data"] = getattr(d["data"], "path", None) and str(d["data"].path)
        d["rule"] = {"name": self.rule.name, **asdict(self.rule)}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """The inverse of ``to_dict`` (a saved run's config, for --resume); unknown keys refused.
        A config an older cernet saved reads in today's names (``current_names``)."""
        if not isinstance(d, dict):
            raise ConfigError(f"a train config is a table of options, not {_show(d)}")
        d = current_names(d)
        rd = d.pop("rule", {}) or {}
        if not isinstance(rd, dict):
            raise ConfigError(f"the config's rule is a table, not {_show(rd)}")
        rd = dict(rd)
        if d.get("data", "") is None:
            d.pop("data")  # trained on an object, not a file: the resume check compares its hash
        rule_cls = RULES[stored_rule_name(rd.pop("name", "bptt"))]
        return cls(**_known(cls, d), rule=rule_cls(**_known(rule_cls, rd))).validate()

    def model_config(self, n_classes: int | None = None):
        """The network's ModelConfig: the preset, or the custom nodes/tau/alpha (tau/alpha default
        to the preset's first layers)."""
        from cernet_cli.model.network import ModelConfig

        extra = {"n_classes": n_classes} if n_classes is not None else {}
        base = ModelConfig.from_preset(
            self.preset or auto_of("preset"), activation=self.activation or auto_of("activation"), **extra
        )
        if self.nodes is None and self.tau is None and self.alpha is None:
            return base
        n = list(self.nodes or base.nodes)
        return ModelConfig(
            n,
            list(self.tau or base.tau[: len(n)]),
            list(self.alpha or base.alpha[: len(n)]),
            activation=base.activation,
            preset=None,
            **extra,
        )


def _known(cls, d: dict) -> dict:
    names = {f.name for f in fields(cls)} - {"rule"}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ConfigError(f"unknown train option(s) {', '.join(unknown)}")
    return d


def all_options() -> dict[str, tuple[str, TrainOption]]:
    """Every option by name -> (where: "run" | "bptt" | "release", its TrainOption), the run's first."""
    out = {f.name: ("run", f.metadata["opt"]) for f in fields(TrainConfig) if f.name != "rule"}
    for where, cls in RULES.items():
        for f in fields(cls):
            out.setdefault(f.name, (where, f.metadata["opt"]))
    return out


def auto_of(name: str, cls=None):
    """What option ``name`` (of ``cls``, by default the run's) trains with when it is auto and no recipe sets it."""
    return next(f for f in fields(cls or TrainConfig) if f.name == name).metadata["opt"].auto


def from_options(rule: str | None = None, base: TrainConfig | None = None, **kw) -> TrainConfig:
    """A TrainConfig from flat options (the options given to ``cernet train``, a sweep grid's
    values): run options and the rule's options, over ``base`` (a saved run's config for --resume,
    ``paper_config()``); validated.  An old spelling is refused in one line naming the new one.
    ``rule``: bptt | release (None: the base's rule, else bptt)."""
    r = rule_name(rule) if rule is not None else (base.rule.name if base is not None else "bptt")
    for k in kw:
        if renamed(k, r):
            raise ConfigError(renamed(k, r))
    flat: dict[str, Any] = dict(kw)
    run_names = {f.name for f in fields(TrainConfig)} - {"rule"}
    rule_cls = RULES[r]
    rule_names = {f.name for f in fields(rule_cls)}
    other = {f.name for c in RULES.values() for f in fields(c)} - rule_names
    wrong = sorted(k for k in flat if k in other and k not in run_names and flat[k] is not None)
    if wrong:
        raise ConfigError(f"{wrong[0]} applies to --rule {'release' if r == 'bptt' else 'bptt'} only")
    unknown = sorted(set(flat) - run_names - rule_names - other)
    if unknown:
        raise ConfigError(f"unknown train option(s) {', '.join(unknown)}")
    given = {k: v for k, v in flat.items() if k in rule_names}
    rc = replace(base.rule, **given) if base is not None and base.rule.name == r else rule_cls(**given)
    run = {f.name: getattr(base, f.name) for f in fields(TrainConfig) if f.name != "rule"} if base is not None else {}
    run.update({k: v for k, v in flat.items() if k in run_names})
    return TrainConfig(**run, rule=rc).validate()


def paper_config(rule: str = "bptt") -> TrainConfig:
    """The paper's protocol (``--paper``): F, 10 seeds, 10,000 epochs, and for bptt the paper's rate."""
    r = rule_name(rule)
    return from_options(r, **{k: v for k, v in PAPER.items() if k != "lr" or r == "bptt"})


# --- auto: the defaults chosen from the data, resolved in one place -------------------------------
def resolve(cfg: TrainConfig, ds) -> TrainConfig:
    """``cfg`` with every auto (None) option filled for the data ``ds``: the rule's own run
    defaults first (the release trains leaky_relu), then ``training.recipe.auto_recipe(ds)`` for
    the options not set, then each option's declared ``auto`` value.  The recipe's rate and
    schedules go with its epochs: with epochs given, an auto lr is the paper's 3e-3 (the field's
    auto).  Validated, and marked ``resolved``: a resolved config comes back as it is (the CLI
    resolves it to say what trains, and ``train`` does not again).  The input is not changed."""
    if cfg.resolved:
        return cfg
    from cernet_cli.training.recipe import auto_recipe

    out = replace(cfg, rule=replace(cfg.rule))
    epochs_given = cfg.epochs is not None
    scale = coerce("epochs_scale", TrainConfig.__dataclass_fields__["epochs_scale"].metadata["opt"], cfg.epochs_scale)
    # the recipe is the BPTT rule's (the release trains as released); its rate and schedules are
    # tuned for its own epochs, so they give way to epochs given (--epochs, --paper)
    recipe = dict(auto_recipe(ds)) if isinstance(cfg.rule, BPTTConfig) else {}
    if cfg.preset is not None or cfg.nodes is not None:  # the user's network (a custom one has no preset): none of the recipe's
        recipe = {k: v for k, v in recipe.items() if k not in ("preset", "nodes", "tau", "alpha")}
    if epochs_given:
        recipe = {k: v for k, v in recipe.items() if k not in WITH_EPOCHS}
        if scale != 1.0:
            raise ConfigError(
                f"--epochs-scale scales the epochs chosen from the data; with --epochs {cfg.epochs} given "
                "(or --paper) give that number alone"
            )
    for key, value in out.rule.run_defaults.items():
        if getattr(out, key) is None:
            setattr(out, key, value)
    run_names = {f.name for f in fields(TrainConfig)} - {"rule"}
    rule_names = {f.name for f in fields(out.rule)}
    for key, value in recipe.items():
        if key in run_names and getattr(out, key) is None:
            setattr(out, key, value)
        elif key in rule_names and getattr(out.rule, key) is None:
            setattr(out.rule, key, value)
    for obj in (out, out.rule):  # what no recipe set: each option's declared auto
        for f in fields(obj):
            o = f.metadata.get("opt")
            if o is not None and o.auto is not None and getattr(obj, f.name) is None:
                if not (f.name == "preset" and out.nodes is not None):  # a custom network has no preset
                    setattr(obj, f.name, o.auto)
    if not epochs_given and scale != 1.0:  # the epochs chosen for the user, times the scale; the
        # resolved config says the epochs that train (as for every recipe value), so resolving it again
        # changes nothing
        out.epochs, out.epochs_scale = max(1, min(MAX_EPOCHS, int(round(out.epochs * scale)))), 1.0
    out.validate()
    out.resolved = True
    return out


RUN_SETTINGS = ("data", "save_every", "threads", "device", "kernel")  # where and how often, not what is trained


def resume_key(config: dict) -> dict:
    """The part of a resolved config (``to_dict``) a resumed run must share with the stopped one
    (the data are compared by their content hash, the device by the run's settings)."""
    # epochs_scale is in the epochs compared (resolve multiplies them, then sets it to 1): a run saved before
    # it existed resumes
    return {k: v for k, v in config.items() if k not in RUN_SETTINGS and k != "epochs_scale"}
