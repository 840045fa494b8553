"""`cernet backends`: every backend registered under the `cernet.backends` entry-point group."""

from __future__ import annotations

from dataclasses import asdict

from rich.markup import escape
from rich.table import Table

from cernet_cli.cli.common import JsonOpt, console, friendly_errors, out, write_json


def backend_info() -> list[dict]:
    """What each discovered backend is, whether it works here, and what is missing if not."""
    from cernet_cli.robot.registry import discover, plugin_error

    rows = []
    for name, entry in discover().items():
        try:
            rows.append(_backend_row(name, entry))
        except BaseException as e:  # a plugin failing anywhere (its import, a property of its class) is its own row
            why = plugin_error(e)
            if why is None:  # a real Ctrl-C or stop signal: the command stops
                raise
            rows.append(_broken_row(name, entry, why))
    return rows


def _blank_row(name: str, entry) -> dict:
    return {
        "name": name,
        "entry_point": entry.value,
        "distribution": entry.dist,
        "usable": False,
        "missing": [],
        "install": None,
        "description": "",
        "options": [],
        "features": {},
        "shadowed": entry.shadowed,
    }


def _broken_row(name: str, entry, why: str) -> dict:
    from cernet_cli.robot.registry import install_hint

    row = _blank_row(name, entry)
    row.update(broken=True, error=why, install=f"fix or uninstall {entry.dist}" if entry.dist else install_hint(name))
    return row


def _backend_row(name: str, entry) -> dict:
    """One backend's row; whatever its plugin raises (importing it, reading its options) goes up."""
    from cernet_cli.robot.registry import install_hint

    row = _blank_row(name, entry)
    cls = entry.load()
    miss = cls.missing()
    row.update(
        description=str(cls.description),
        missing=miss,
        usable=not miss,
        features=asdict(cls.features),
        options=[{"name": o.name, "default": o.default, "help": o.help} for o in cls.options],
    )
    if miss:
        row["install"] = cls.install_command() or install_hint(name)
    by = cls.missing_by_variant()
    if by:
        row["variants"] = {v: {"usable": not m and not miss, "missing": m} for v, m in by.items()}
        if not miss and all(by.values()):  # no way of reaching the robot works here
            row["usable"] = False
            row["missing"] = sorted({m for ms in by.values() for m in ms})
        if any(by.values()):
            row["install"] = cls.install_command() or install_hint(name)
    return row


def backends(json_out: JsonOpt = None):
    """List the robot and simulator backends found (built-in and plugins), usable or not.

    Example: [bold]cernet backends --json backends.json[/]

    A backend is a Python entry point in the group [bold]cernet.backends[/]; pass its options as
    [bold]--backend NAME -o key=value[/] to record, generate, perturb and infer.
    """
    with friendly_errors():
        rows = backend_info()
        t = backends_table(rows)
        out.print(t)
        if any(r["options"] for r in rows):
            out.print(options_table(rows))
        if not rows:
            console.print("no backend registered (is cernet installed? `pip install -e .`)")
        write_json(json_out, {"backends": rows})


def backends_table(rows: list[dict]) -> Table:
    """One row per backend; every string escaped (install hints hold [extras]) and folded, never cut."""
    t = Table(title="cernet backends")
    for c in ("name", "usable", "what", "options", "features / missing"):
        t.add_column(c, overflow="fold")
    for r in rows:
        feats = r["features"]
        if r["usable"]:
            f = escape(
                ", ".join(
                    k.removeprefix("can_")
                    for k in ("can_move", "can_compliant", "can_push", "can_demonstrate", "simulated")
                    if feats.get(k)
                )
                + f"; {1 / feats['control_period']:.0f} Hz"
            )
        else:
            f = "[red]" + escape(", ".join(r["missing"]) or r.get("error", "")) + "[/] -> " + escape(str(r["install"]))
        usable = "[green]yes[/]" if r["usable"] else "[red]no[/]"
        if r.get("variants"):  # per transport: "serial: yes, can: no"
            usable = ", ".join(
                f"{v}: {'[green]yes[/]' if x['usable'] else '[red]no[/] (needs ' + escape(', '.join(x['missing'])) + ')'}"
                for v, x in r["variants"].items()
            )
            if r["usable"] and any(not x["usable"] for x in r["variants"].values()):
                f += f"; others -> {escape(str(r['install']))}"
        opts = escape(", ".join(f"{o['name']}={_value(o['default'])}" for o in r["options"]))
        what = r["description"] or r["entry_point"]
        if r.get("shadowed"):  # a plugin that registered the same name: ignored
            what += f" (ignored: {'; '.join(r['shadowed'])})"
        t.add_row(escape(r["name"]), "[red]broken[/]" if r.get("broken") else usable, escape(what), opts, f)
    return t


def _value(v) -> str:
    """An option's default as it is written after ``-o key=``."""
    return str(v).lower() if isinstance(v, bool) else f"{v:.6g}" if isinstance(v, float) else "unset" if v is None else str(v)


def options_table(rows: list[dict]) -> Table:
    """Every option of every backend: ``-o NAME=VALUE``, its default and what it does."""
    t = Table(title="backend options (pass as --backend NAME -o option=value)")
    for c in ("backend", "option", "default", "what it does"):
        t.add_column(c, overflow="fold")
    for r in rows:
        for i, o in enumerate(r["options"]):
            t.add_row(
                escape(r["name"]) if i == 0 else "", escape(o["name"]), escape(_value(o["default"])), escape(o["help"] or "")
            )
        if r["options"]:
            t.add_section()
    return t
