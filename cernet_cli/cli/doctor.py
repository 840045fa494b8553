"""`cernet doctor`: check the environment and say what to fix."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from cernet_cli.cli.common import JsonOpt, console, friendly_errors, out, write_json

STYLE = {"OK": "green", "WARN": "yellow", "FAIL": "bold red"}


def doctor(
    train: Annotated[bool, typer.Option("--train/--no-train", help="Also train a tiny model for a few epochs (a few seconds).")] = True,
    json_out: JsonOpt = None,
):
    """Check Python, torch (CPU/CUDA, threads), numpy, placo, pinocchio, rerun-sdk (and a display
    for its viewer), the DTW C extension, safetensors, every installed backend's extras, the
    built-in alphabet and a tiny training run; print OK / WARN / FAIL with a fix for each.

    Example: [bold]cernet doctor --json doctor.json[/]

    Exit code 0 unless an essential check fails (then 1): WARN rows only limit what cernet can do.
    """
    from cernet_cli.doctor import FAIL, essential_failures, run_checks

    with friendly_errors():
        with console.status("checking...") as status:
            checks = run_checks(train=train, on_check=lambda c: status.update(f"checked {c.name}"))
        table = Table(title="cernet doctor")
        table.add_column("check")
        table.add_column("status")
        table.add_column("found")
        table.add_column("fix")
        for c in checks:
            table.add_row(escape(c.name) + (" *" if c.essential else ""), f"[{STYLE[c.status]}]{c.status}[/]",
                          escape(str(c.detail)), escape(str(c.fix)))   # "cernet[dynamixel]" is text, not markup
        out.print(table)
        bad = essential_failures(checks)
        n_warn = sum(c.status == "WARN" for c in checks)
        n_fail = sum(c.status == FAIL for c in checks)
        out.print(f"* essential.  {len(checks) - n_warn - n_fail} OK, {n_warn} WARN, {n_fail} FAIL"
                  + ("" if not bad else f"; cernet cannot run until these are fixed: {', '.join(c.name for c in bad)}"))
        write_json(json_out, {"ok": not bad, "checks": [c.to_dict() for c in checks]})
        if bad:
            raise typer.Exit(1)
