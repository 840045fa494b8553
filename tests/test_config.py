"""training/config.py: one declaration per train option, and every surface derived from it
(`cernet train`'s options, the sweep's grid keys, the ranges, the auto defaults, run.json)."""

from __future__ import annotations

import json
from dataclasses import fields

import pytest
from typer.testing import CliRunner

from cernet_cli.cli import app
from cernet_cli.training import sweep as S
from cernet_cli.training.config import (
    BPTTConfig,
    ConfigError,
    ReleaseConfig,
    TrainConfig,
    all_options,
    from_options,
    resolve,
)

runner = CliRunner()

# a value of every sweepable option that is valid and differs from its default
SAMPLE = {
    "preset": "A",
    "nodes": "8:4",
    "tau": "2:4",
    "alpha": "1e-2:1e-3",
    "activation": "leaky_relu",
    "seeds": 2,
    "first_seed": 3,
    "epochs": 2,
    "augment": "human",
    "augment_copies": 2,
    "augment_seed": 5,
    "lr": 2e-2,
    "truncate": 5,
    "schedule": "cosine",
    "warmup": 1,
    "alpha_decay_at": 0.5,
    "take_codes": True,
    "batch": 4,
    "prefix_loss": True,
    "prefix_share": 0.5,
    "recover": False,
    "learn_upper_recurrent": True,
    "alpha_x_decay": False,
    "decay_end": 0.5,
    "init": "default",
    "mean_deltas": True,
    "keep": "best",
    "clamp": 3.0,
    "alpha_x": 0.02,
    "alpha_h": 0.1,
    "lr_out": 0.02,
    "lr_c": 0.01,
    "lr_hidden": "0.01:0.02",
    "clip": 2.0,
}


def _cli_names():
    from cernet_cli.cli.train import config_options

    return {p.name for p in config_options()}


def test_every_sweepable_option_is_a_grid_key_and_reaches_the_runs_config():
    """Walk the config's fields: each one marked sweep is an axis of the grid, and its value gets
    into the run's TrainConfig (so the sweep takes every train option by construction)."""
    opts = {k: v for k, v in all_options().items() if v[1].sweep}
    assert set(opts) == set(SAMPLE)  # a new field needs a sample here
    for key, (where, _) in opts.items():
        rule = "release" if where == "release" else "bptt"
        extra = {"nodes": "8:4", "tau": "2:4"} if key == "alpha" else {"nodes": "8:4"} if key == "tau" else {}
        extra.update({"nodes": "8:4"} if key == "lr_hidden" else {})
        grid = {"preset": "A", "rule": rule, "epochs": 2, **extra, key: [SAMPLE[key]]}
        (spec,) = S.expand_grid(grid)
        assert spec.error is None, (key, spec.error)
        conf = spec.config
        got = getattr(conf.rule if where != "run" else conf, key)
        want = from_options(rule, **{key: SAMPLE[key]}).validate()
        assert got == getattr(want.rule if where != "run" else want, key), key


def test_train_options_are_the_configs_fields():
    """`cernet train`'s options are derived from the fields marked cli (one declaration each)."""
    cli = {
        f.name for c in (TrainConfig, BPTTConfig, ReleaseConfig) for f in fields(c) if f.name != "rule" and f.metadata["opt"].cli
    }
    assert _cli_names() == cli
    r = runner.invoke(app, ["train", "--help"], env={"COLUMNS": "200"})
    for name in cli:
        assert "--" + name.replace("_", "-") in r.output, name


def test_sweep_with_schedule_and_augment_runs(tmp_path):
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.data.dataset import save_dataset

    data = save_dataset(builtin_alphabet().select(["a", "b"]), tmp_path / "ab.npz")
    r = runner.invoke(
        app,
        [
            "sweep",
            "-p",
            "A",
            "--epochs",
            "2",
            "--set",
            "schedule=cosine",
            "--set",
            "augment=human",
            "--data",
            str(data),
            "--engine",
            "local",
            "--out",
            str(tmp_path / "sw"),
        ],
    )
    assert r.exit_code == 0, r.output
    run = json.loads((tmp_path / "sw" / "A_bptt" / "run.json").read_text())
    assert run["config"]["rule"]["schedule"] == "cosine" and run["config"]["augment"] == "human"
    assert run["augment"]["level"] == "human"


@pytest.mark.parametrize(
    "grid",
    [
        "epochs = true",
        "epochs = 2.9",
        "preset = []",
        "save_every = 0",
        "seeds = 0",
        "epochs = -5",
        "lr = inf",
        'preset = "Z"',
        "data = 5",
        "[data]\nx = 1",
        "[lr]\nx = 1",
        "augment_copies = 100000000",
        'schedule = "wild"',
    ],
)
def test_a_bad_grid_is_refused_up_front_in_one_line(tmp_path, grid):
    (tmp_path / "g.toml").write_text(grid + "\n")
    r = runner.invoke(app, ["sweep", "--grid", str(tmp_path / "g.toml"), "--engine", "local", "--out", str(tmp_path / "sw")])
    assert r.exit_code == 2, r.output
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in r.output, r.output
    assert not (tmp_path / "sw").exists()  # nothing made


@pytest.mark.parametrize(
    "args, says",
    [
        (["--epochs", "1e11"], "epochs"),
        (["--seeds", "1e7"], "seeds"),
        (["--augment-copies", "1e8"], "augment_copies"),
        (["--lr", "1e300"], "learning rate"),
        (["--epochs", "2.9"], "whole number"),
        (["--seeds", "0"], "seeds"),
        (["--epochs", "-5"], "epochs"),
        (["--lr", "inf"], "learning rate"),
        (["--preset", "Z"], "unknown preset"),
        (["--schedule", "wild"], "schedule"),
        (["--nodes", "8,x"], "nodes"),
        (["--nodes", "8,4", "--tau", "2"], "one value per layer"),
    ],
)
def test_bad_train_options_are_refused_up_front_in_one_line(tmp_path, args, says):
    r = runner.invoke(app, ["train", "--preset", "A", "--epochs", "2", *args, "--out", str(tmp_path / "r")])
    assert r.exit_code == 2, r.output
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and says in lines[0], r.stderr
    assert not (tmp_path / "r").exists()


def test_the_api_refuses_the_same_values():
    for kw in ({"epochs": True}, {"epochs": 2.9}, {"seeds": 0}, {"lr": float("inf")}, {"preset": "Z"}, {"augment_copies": 10**8}):
        with pytest.raises(ConfigError):
            from_options("bptt", **{"preset": "A", **kw}).validate()
    with pytest.raises(ConfigError, match="--rule release"):
        from_options("bptt", learn_upper_recurrent=True)
    with pytest.raises(ConfigError, match="--rule bptt"):
        from_options("release", lr=1e-3)


@pytest.mark.parametrize(
    "call, says",
    [
        (lambda: from_options("reference"), "rule 'reference' is now 'release' (--rule release)"),
        (lambda: from_options("bptt", seed_offset=4), "seed_offset is now first_seed"),
        (lambda: from_options("bptt", alpha_decay=0.5), "alpha_decay is now alpha_decay_at"),
        (lambda: from_options("release", alpha_decay=False), "alpha_decay is now alpha_x_decay"),
        (lambda: from_options("release", init="reference"), "init 'reference' is now 'release'"),
        (lambda: S.expand_grid({"preset": "A", "rule": ["bptt", "reference"]}), "rule 'reference' is now 'release'"),
        (lambda: S.expand_grid({"preset": "A", "rule": "release", "alpha_decay": [True, False]}), "is now alpha_x_decay"),
        (lambda: S.expand_grid({"preset": "A", "rule": ["bptt", "release"], "alpha_decay": 0.5}), "alpha_decay_at (--rule bptt)"),
        (lambda: S.expand_grid({"preset": "A", "seed_offset": 2}), "seed_offset is now first_seed"),
    ],
)
def test_the_api_and_a_grid_refuse_an_old_spelling_naming_the_new_one(call, says):
    with pytest.raises(ConfigError) as e:
        call()
    assert says in str(e.value) and "\n" not in str(e.value)


def test_auto_is_resolved_from_the_recipe_only_where_not_set(monkeypatch):
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.training import recipe

    ds = builtin_alphabet()
    bare = resolve(TrainConfig(), ds)
    assert (bare.preset, bare.seeds, bare.epochs, bare.rule.lr) == ("C", 1, 2000, 1.5e-2)  # one take per class
    assert resolve(TrainConfig(epochs=30), ds).rule.lr == 3e-3  # explicit epochs keep the paper's rate
    monkeypatch.setattr(
        recipe, "auto_recipe", lambda ds: {"preset": "B", "schedule": "cosine", "lr": 5e-3, "epochs": 40, "alpha_decay_at": 0.8}
    )
    c = resolve(TrainConfig(preset="C", rule=BPTTConfig(schedule="constant")), ds)
    assert (c.preset, c.epochs, c.rule.lr, c.rule.schedule, c.rule.alpha_decay_at) == ("C", 40, 5e-3, "constant", 0.8)
    rel = resolve(TrainConfig(rule=ReleaseConfig()), ds)
    assert rel.activation == "leaky_relu" and rel.preset == "E"  # the release trains as released: no recipe


def test_config_round_trips_through_run_json(tmp_path):
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.data.dataset import save_dataset
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    ds = str(save_dataset(builtin_alphabet().select(["a", "b"]), tmp_path / "ab.npz"))
    for rule in (BPTTConfig(lr=1e-2, schedule="cosine"), ReleaseConfig(keep="best")):
        out = tmp_path / rule.name
        train(TrainConfig(data=ds, preset="A", epochs=2, threads=1, device="cpu", rule=rule), out=out)
        run = json.loads((out / "run.json").read_text())
        back = TrainConfig.from_dict(run["config"])
        assert back.to_dict() == run["config"] and type(back.rule) is type(rule)
        assert all(getattr(back.rule, k) == v for k, v in vars(rule).items() if v is not None)  # auto: resolved
        assert set(run["data"]) >= {"source", "path", "sha256", "n"}  # the same block for both rules


def test_cli_resume_reloads_the_saved_config(tmp_path):
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.data.dataset import save_dataset
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    class Killed(Exception):
        pass

    def stop(done, loss, best):
        if done == 3:
            raise Killed

    data = str(save_dataset(builtin_alphabet().select(["a", "b"]), tmp_path / "ab.npz"))
    out = tmp_path / "run"
    with pytest.raises(Killed):
        train(
            TrainConfig(preset="A", epochs=5, save_every=2, threads=1, rule=BPTTConfig(lr=2e-2, schedule="cosine")),
            data,
            out=out,
            progress=stop,
        )
    r = runner.invoke(app, ["train", "--resume", "--out", str(out), "--threads", "1", "--device", "cpu"])
    assert r.exit_code == 0, r.output  # no options: those of the run
    run = json.loads((out / "run.json").read_text())
    assert run["epochs"] == 5 and run["resumed_from"] == 2 and run["config"]["rule"]["schedule"] == "cosine"


def test_the_release_rule_is_called_release_in_its_files_and_folders(tmp_path):
    assert isinstance(from_options("release").rule, ReleaseConfig)
    assert {s.rule for s in S.expand_grid({"preset": "A", "rule": ["release", "bptt"]})} == {"release", "bptt"}
    common = ["--preset", "A", "--epochs", "1", "--threads", "1"]
    r = runner.invoke(app, ["train", "--rule", "release", *common, "--save-every", "1", "--out", str(tmp_path / "r")])
    assert r.exit_code == 0, r.output
    run = json.loads((tmp_path / "r" / "run.json").read_text())
    assert run["config"]["rule"]["name"] == "release" and run["rule"] == "release" and "release" in run
    assert json.loads((tmp_path / "r" / "seed_00.json").read_text())["training"]["rule"] == "release"
    r = runner.invoke(
        app, ["sweep", "--rule", "bptt,release", *common[:-2], "--seeds", "1", "--engine", "local", "--out", str(tmp_path / "s")]
    )
    assert r.exit_code == 0, r.output
    assert {p.name for p in (tmp_path / "s").iterdir() if p.is_dir()} == {"A_bptt", "A_release"}
    sweep = json.loads((tmp_path / "s" / "sweep.json").read_text())
    assert {n: r["rule"] for n, r in sweep["runs"].items()} == {"A_bptt": "bptt", "A_release": "release"}


@pytest.mark.parametrize(
    "args, says",
    [
        (["train", "--rule", "reference"], "error: rule 'reference' is now 'release' (--rule release)"),
        (["train", "--rule", "release", "--no-alpha-decay"], "error: --no-alpha-decay is now --no-alpha-x-decay"),
        (["train", "--rule", "release", "--alpha-decay"], "error: --alpha-decay is now --alpha-x-decay"),
        (["train", "--rule", "release", "--init", "reference"], "error: init 'reference' is now 'release'"),
        (["sweep", "--rule", "bptt,reference", "--engine", "local"], "error: rule 'reference' is now 'release' (--rule release)"),
        (
            ["sweep", "--rule", "release", "--set", "alpha_decay=false", "--engine", "local"],
            "error: alpha_decay is now alpha_x_decay",
        ),
        (["sweep", "--set", "seed_offset=3", "--engine", "local"], "error: seed_offset is now first_seed"),
    ],
)
def test_the_cli_refuses_an_old_spelling_in_one_line_naming_the_new_one(tmp_path, args, says):
    """An old spelling (an option's value, a flag, a --set key) is refused before anything starts:
    one line naming the new spelling, exit 2, no folder made, no warning."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = runner.invoke(app, [*args, "--preset", "A", "--epochs", "1", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2, r.output
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert lines == [lines[0]] and lines[0].startswith(says), r.stderr
    assert not (tmp_path / "o").exists() and not [w for w in caught if issubclass(w.category, DeprecationWarning)]


def test_an_old_spelling_in_a_grid_file_is_refused_naming_the_new_one(tmp_path):
    (tmp_path / "g.toml").write_text('preset = "A"\nrule = "release"\nalpha_decay = [true, false]\n')
    r = runner.invoke(app, ["sweep", "--grid", str(tmp_path / "g.toml"), "--engine", "local", "--out", str(tmp_path / "sw")])
    assert r.exit_code == 2 and r.stderr.strip() == "error: alpha_decay is now alpha_x_decay", r.output
    assert not (tmp_path / "sw").exists()


def test_train_takes_the_config_whole_and_the_cli_resolves_it_once(tmp_path, monkeypatch):
    """`cernet train` hands train() its TrainConfig (no keyword round trip): the recipe and the
    defaults are applied once, by one resolve; train() takes a resolved config as it is."""
    from cernet_cli.training import config as C

    assert not hasattr(TrainConfig, "keywords")
    real, work = C.resolve, []

    def counting(cfg, ds):
        if not cfg.resolved:
            work.append(cfg)
        return real(cfg, ds)

    monkeypatch.setattr(C, "resolve", counting)
    r = runner.invoke(
        app, ["train", "--preset", "A", "--epochs", "2", "--threads", "1", "--no-calibrate", "--out", str(tmp_path / "r")]
    )
    assert r.exit_code == 0, r.output
    assert len(work) == 1
    run = json.loads((tmp_path / "r" / "run.json").read_text())
    assert run["config"]["epochs"] == 2 and run["config"]["rule"]["lr"] == 3e-3


def test_the_auto_options_take_their_declared_values_where_no_recipe_sets_them(monkeypatch):
    """The values an auto option trains with when the data's recipe leaves it are declared on the
    field (TrainOption.auto), not written again in resolve."""
    from cernet_cli import constants as K
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.training import recipe
    from cernet_cli.training.config import auto_of

    monkeypatch.setattr(recipe, "auto_recipe", lambda ds: {})
    c = resolve(TrainConfig(), builtin_alphabet())
    assert (c.preset, c.seeds, c.epochs, c.activation) == tuple(auto_of(k) for k in ("preset", "seeds", "epochs", "activation"))
    assert c.rule.lr == auto_of("lr", BPTTConfig) == K.LEARNING_RATE
    for f in fields(BPTTConfig):
        if f.metadata["opt"].auto is not None:
            assert getattr(c.rule, f.name) == f.metadata["opt"].auto, f.name
    assert resolve(c, builtin_alphabet()) is c  # resolved once: taken as it is


def test_the_clamp_switch_is_the_configs_on_off_pair():
    """--clamp/--no-clamp (and clamp=true/false in a grid or the API) give the declared pair, (2.0, None)."""
    assert from_options("release", clamp=True).rule.clamp == 2.0
    assert from_options("release", clamp=False).rule.clamp is None
    assert from_options("release", clamp=3.0).rule.clamp == 3.0
    (spec,) = S.expand_grid({"preset": "A", "rule": "release", "clamp": [False]})
    assert spec.config.rule.clamp is None


def test_a_sweep_run_holds_its_train_config():
    specs = S.expand_grid({"preset": "A", "rule": ["bptt", "release"], "lr": [1e-2], "keep": ["best"], "epochs": 3})
    by = {s.rule: s.config for s in specs}
    assert isinstance(by["bptt"], TrainConfig) and by["bptt"].rule.lr == 1e-2 and by["bptt"].epochs == 3
    assert isinstance(by["release"].rule, ReleaseConfig) and by["release"].rule.keep == "best"
    assert not hasattr(S.RunSpec, "train_kwargs")


def test_the_demo_holds_a_train_config():
    from cernet_cli.experiments.demo import DemoConfig

    d = DemoConfig()
    assert isinstance(d.train, TrainConfig) and (d.train.preset, d.train.epochs, d.train.rule.lr) == ("C", 2000, 1.5e-2)
    assert not hasattr(DemoConfig, "paper") and not {"preset", "epochs", "lr", "alpha_decay"} & {
        f.name for f in fields(DemoConfig)
    }
