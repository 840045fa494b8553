"""The `cernet` command line: one module per command, each a thin layer over the Python API."""

from __future__ import annotations

import inspect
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
    ("sweep", "sweep", "sweep"),
]
GROUPS = [
    ("data", "data", "app"),
    ("sim", "sim", "app"),
]
# one line each in `cernet --help` (fits 80 columns); the docstring stays the command's own --help
SHORT_HELP = {
    "demo": "Train, generate, perturb, recognise on the simulator: one report.",
    "train": "Train CERNet (defaults from the data; --paper: the paper's).",
    "backends": "List the robot and simulator backends, usable or not.",
    "record": "Record demonstrations: move the arm by hand along each letter.",
    "evaluate": "The paper's Tables II and III, figures and a report from runs.",
    "generate": "Draw learned letters in closed loop on a robot or simulator.",
    "perturb": "Disturb a letter at steps 40-45 and measure the recovery.",
    "doctor": "Check the environment and say what to fix.",
    "infer": "Recognise online which letter is drawn, with a confidence.",
    "sweep": "Train a grid of runs on Ray (or here, one by one), resumable.",
}


def _version(value: bool):
    if value:
        from cernet_cli import __version__

        typer.echo(f"cernet {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit.")):
    """A motor memory for robot arms (CERNet)."""


def _no_bool_metavar():
    """Flags (--paper, --dtw/--no-dtw, --help) show no `<bool>` type in --help."""
    try:
        from typer.core import TyperOption
    except ImportError:  # another typer layout: leave its help as it is
        return
    orig = TyperOption.display_type_rich

    def display_type_rich(self, ctx):
        return None if getattr(self, "is_flag", False) and self.metavar is None else orig(self, ctx)

    TyperOption.display_type_rich = display_type_rich


def reflow(doc: str | None) -> str | None:
    """A docstring as --help shows it at any width: the lines of a paragraph joined into one (rich
    markup keeps single newlines, which broke sentences mid-line at 80 columns); example lines
    (``[bold]cernet ...``) and the line after a colon stay lines of their own."""
    if not doc:
        return doc
    out = []
    for para in inspect.cleandoc(doc).split("\n\n"):
        lines = [line.strip() for line in para.splitlines() if line.strip()]
        text = lines[0] if lines else ""
        for prev, line in zip(lines, lines[1:]):
            keep = line.startswith(("[bold]cernet", "cernet ")) or prev.endswith(":")
            text += ("\n" if keep else " ") + line
        out.append(text)
    return "\n\n".join(out)


def _register():
    _no_bool_metavar()
    for name, mod, fn in COMMANDS:
        f = getattr(import_module(f".{mod}", __name__), fn)
        app.command(name, short_help=SHORT_HELP.get(name), help=reflow(f.__doc__))(f)
    for name, mod, attr in GROUPS:
        m = import_module(f".{mod}", __name__)
        app.add_typer(getattr(m, attr), name=name)


_register()


def main():
    from cernet_cli.signals import run_process

    run_process(app)  # stops handled for the whole process, before and after the command too
