"""The CLI as a whole: every command builds, and no two options of one command share a name."""

import typer.main

from cernet_cli.cli import app


def _commands(group, prefix=()):
    for name, cmd in group.commands.items():
        if hasattr(cmd, "commands"):  # a sub-group (typer 0.29 vendors its own click)
            yield from _commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


def test_no_command_has_clashing_option_names():
    root = typer.main.get_command(app)
    seen_any = 0
    for path, cmd in _commands(root):
        names = [opt for p in cmd.params for opt in list(p.opts) + list(p.secondary_opts)]
        dup = sorted({n for n in names if names.count(n) > 1})
        assert not dup, f"cernet {' '.join(path)}: option(s) {dup} defined twice"
        seen_any += 1
    assert seen_any >= 10


def test_infer_has_separate_trial_and_model_seeds():
    root = typer.main.get_command(app)
    infer = root.commands["infer"]
    opts = {o for p in infer.params for o in p.opts}
    assert {"--seed", "--model-seed"} <= opts
