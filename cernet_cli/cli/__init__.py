"""The `cernet` command line: one module per command, each a thin layer over the Python API."""

from __future__ import annotations

from importlib import import_module

import typer

app = typer.Typer(
    name="cernet",
    help="A motor memory for robot arms: record demonstrations, train CERNet, reproduce them in "
         "closed loop, recognise online what a person is doing, and say how confident it is.",
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_show_locals=False,
)

# (command name, module, function) -- a module per command; groups are Typer sub-apps.
COMMANDS = [
    ("demo", "demo", "demo"),
    ("train", "train", "train"),
    ("backends", "backends", "backends"),
    ("record", "record", "record"),
    ("evaluate", "evaluate", "evaluate"),
    ("generate", "generate", "generate"),
    ("perturb", "perturb", "perturb"),
    ("doctor", "doctor", "doctor"),
    ("infer", "infer", "infer"),
]
GROUPS = [
    ("data", "data", "app"),
    ("sim", "sim", "app"),
]


def _version(value: bool):
    if value:
        from cernet_cli import __version__
        typer.echo(f"cernet {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")):
    """A motor memory for robot arms (CERNet)."""


def _register():
    for name, mod, fn in COMMANDS:
        m = import_module(f".{mod}", __name__)
        app.command(name)(getattr(m, fn))
    for name, mod, attr in GROUPS:
        m = import_module(f".{mod}", __name__)
        app.add_typer(getattr(m, attr), name=name)


_register()


def main():
    app()
