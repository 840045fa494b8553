"""Every default `--help` prints is the one a bare run uses: `cernet train`'s, derived from the
config's fields, against the config a bare `cernet train` resolves (the built-in alphabet, and a
recording with several takes a letter); every command's against its own parameters."""

from __future__ import annotations

import re

import numpy as np
import pytest
import typer
import typer.main
from typer._click.core import Context  # typer 0.29 vendors its own click
from typer.core import TyperOption as Option
from typer.testing import CliRunner

from cernet_cli.cli import app


def _commands(group, prefix=()):
    for name, cmd in getattr(group, "commands", {}).items():
        if hasattr(cmd, "commands"):  # a sub-group
            yield from _commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


def _shown(param, ctx) -> str | None:
    """The default as `--help` prints it ("[default: X]"), or None."""
    rec = param.get_help_record(ctx)
    m = re.search(r"\[default: (.*)\]\s*$", rec[1] if rec else "")
    return m.group(1).strip("()") if m else None


def _text(v) -> str:
    if isinstance(v, bool) or v is None:
        return {True: "on", False: "off", None: "None"}[v]
    return f"{v:,}" if isinstance(v, int) else f"{v:g}" if isinstance(v, float) else str(v)


def _takes(k: int):
    """The built-in letters, k takes each (3: full batches; 5: mini-batches, training/recipe.py)."""
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.data.format import Dataset

    ds = builtin_alphabet()
    return Dataset(np.concatenate([ds.trajectories] * k), ds.labels * k, ds.dt, {"source": f"{k} takes"})


def test_train_help_shows_the_defaults_a_bare_run_uses():
    from dataclasses import fields

    from cernet_cli.cli.train import FROM_DATA, cli_config, config_for
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.training.config import BPTTConfig, ReleaseConfig, TrainConfig
    from cernet_cli.training.recipe import auto_recipe

    cmd = typer.main.get_command(app).commands["train"]
    ctx = Context(cmd)
    given = cli_config(None, {}, False, None, None, None)  # a bare run's options, before the data decides
    bare = config_for(builtin_alphabet())  # ... and after
    recipe = set(auto_recipe(builtin_alphabet())) | set(auto_recipe(_takes(3))) | set(auto_recipe(_takes(5)))
    recipe = {"alpha_decay_at" if k == "alpha_decay" else k for k in recipe}
    checked = 0
    for cls, of in ((TrainConfig, lambda c: c), (BPTTConfig, lambda c: c.rule), (ReleaseConfig, None)):
        for f in fields(cls):
            o = f.metadata.get("opt")
            if o is None or not o.cli:
                continue
            param = next(p for p in cmd.params if p.name == f.name)
            shown = _shown(param, ctx)
            assert shown, f"--{f.name}: no default shown"
            if shown.startswith(FROM_DATA):
                assert getattr(of(given), f.name) is None and f.name in recipe, f.name  # the data decides it
                assert "Default" not in (param.help or ""), f"--{f.name}: the help states another default"
                checked += 1
                continue
            if of is None:  # the release rule's own options: their field defaults
                want = f.default
            else:
                want = getattr(of(bare), f.name)
            first = shown.split(";")[0].strip()
            if f.name == "clamp":
                assert (first == "on") == (want is not None)
            elif f.name == "truncate":
                assert want is None and first == "full BPTT"
            elif f.name == "augment":
                assert want is None and first == "no augmentation"
            else:
                assert first == _text(want), f"--{f.name}: shown {shown!r}, a bare run uses {want!r}"
            checked += 1
    assert checked > 20
    h = " ".join(CliRunner().invoke(app, ["train", "--help"], env={"COLUMNS": "200"}).output.split())
    for stale in ("Default E", "Default 1,500", "Default 3e-3"):
        assert stale not in h


@pytest.mark.parametrize("path", [p for p, _ in _commands(typer.main.get_command(app)) if p != ("train",)], ids=" ".join)
def test_every_commands_help_shows_the_defaults_it_uses(path):
    """Typer prints a parameter's own default; where the help's prose also states a number as the
    default, it is that one."""
    cmd = typer.main.get_command(app)
    for name in path:
        cmd = cmd.commands[name]
    ctx = Context(cmd)
    for param in cmd.params:
        if not isinstance(param, Option):
            continue
        shown = _shown(param, ctx)
        default = param.default
        if shown is not None and not isinstance(param.show_default, str):
            want = default.value if hasattr(default, "value") else default
            shown = shown.split(";")[0].strip()  # "10; 1<=x<=100000": the default, then the range
            ok = (str(want), _text(want), f"{want:g}" if isinstance(want, float) else str(want))
            if isinstance(want, bool):  # a --x/--no-x switch shows the flag a bare run has
                ok = tuple(o.lstrip("-") for o in (param.opts if want else param.secondary_opts)) + ok
            assert shown in ok, f"{' '.join(path)} {param.opts}: {shown!r} vs {default!r}"
        for stated in re.findall(r"\b[Dd]efault:? (-?\d[\d,.]*(?:e-?\d+)?)\b", param.help or ""):
            if isinstance(default, (int, float)) and not isinstance(default, bool):
                assert float(stated.replace(",", "").rstrip(".")) == float(default), f"{' '.join(path)} {param.opts}: {stated}"
