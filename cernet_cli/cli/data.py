"""`cernet data ...`: look at, describe and convert trajectory datasets."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.markup import escape

from cernet_cli.cli.common import (
    RANGES,
    _check_json_path,
    check_output_dir,
    check_output_file,
    console,
    friendly_errors,
    out,
    write_json,
)
from cernet_cli.files import json_text

app = typer.Typer(
    help="Look at, describe and convert trajectory datasets (the built-in alphabet, "
    "the paper's Reachy .npy, PbDlib 2Dletters, $1 unistroke gesture logs, cernet .npz, LeRobot v3 folders).",
    no_args_is_help=True,
)

SourceArg = Annotated[
    str,
    typer.Argument(
        help="'builtin', a cernet .npz, a raw (K, T, 3) .npy, a PbDlib 2Dletters folder, a $1 gesture log folder, "
        "or a LeRobot dataset folder."
    ),
]
LettersOpt = Annotated[Optional[str], typer.Option("--letters", "-l", help="Only these classes, e.g. 'abc'.")]


class Format(str, enum.Enum):
    auto = "auto"
    npy = "npy"
    pbdlib = "pbdlib"
    dollar = "dollar"
    lerobot = "lerobot"


class ExportFormat(str, enum.Enum):
    lerobot = "lerobot"


def load_source(
    src: str,
    fmt: Format = Format.auto,
    letters: str | None = None,
    steps: int | None = None,
    lerobot: dict | None = None,
    dollar: dict | None = None,
):
    """'builtin', a dataset file, a generation's steps.npz, a PbDlib, $1 or LeRobot folder -> Dataset
    (optionally only ``letters``); ``lerobot``, ``dollar``: import_lerobot's, import_dollar's options."""
    from cernet_cli.data.dataset import DatasetError, import_raw_npy, load_dataset
    from cernet_cli.data.dollar import import_dollar, is_dollar

    path = Path(src)
    if fmt == Format.lerobot or (fmt == Format.auto and (path / "meta" / "info.json").is_file()):
        from cernet_cli.data.lerobot import import_lerobot

        ds = import_lerobot(path, steps=steps, **(lerobot or {}))
        return ds.select(list(dict.fromkeys(letters))) if letters else ds
    if fmt == Format.dollar or (fmt == Format.auto and src != "builtin" and is_dollar(path)):
        ds = import_dollar(path, **({"steps": steps} if steps else {}), **(dollar or {}))
        return ds.select(list(dict.fromkeys(_class_names(letters)))) if letters else ds
    if dollar and any(v is not None for v in dollar.values()):
        raise DatasetError(f"{src}: not $1 gesture logs (no .xml files); --subject, --speed and --takes select $1 takes")
    from cernet_cli.data.lerobot import dataset_from_steps, is_steps_file

    if fmt == Format.auto and is_steps_file(path):
        ds = dataset_from_steps(path)
        return ds.select(list(dict.fromkeys(letters))) if letters else ds
    if fmt == Format.pbdlib or (fmt == Format.auto and src != "builtin" and path.is_dir()):
        from cernet_cli.data.pbdlib import import_pbdlib

        ds = import_pbdlib(path, **({"steps": steps} if steps else {}), letters=letters)
        return ds
    if fmt == Format.npy:
        if not path.is_file():
            raise DatasetError(f"{path}: no such file")
        ds = import_raw_npy(path)
    elif src == "builtin" and steps:
        from cernet_cli.data.alphabet import builtin_alphabet

        ds = builtin_alphabet(steps=steps)
    else:
        ds = load_dataset(src)
    if steps and ds.steps != steps:
        raise DatasetError(
            f"{src}: has {ds.steps} steps per trajectory; --steps only resamples the built-in alphabet and PbDlib folders"
        )
    if letters:
        ds = ds.select(list(dict.fromkeys(letters)))
    return ds


def _class_names(letters: str) -> list[str]:
    """``--letters``: 'abc' is three classes, 'arrow,check' two (names longer than a letter)."""
    return [c.strip() for c in letters.split(",") if c.strip()] if "," in letters else list(letters)


def classes_text(classes: list[str]) -> str:
    """'abc' for letters, 'arrow check ...' for longer class names."""
    return "".join(classes) if all(len(c) == 1 for c in classes) else " ".join(classes)


def describe(ds) -> dict:
    """The numbers `cernet data info` shows."""
    import numpy as np

    from cernet_cli.report.figures import pen_down, table_height

    a = ds.trajectories.astype(np.float64)
    down = pen_down(a)
    heights = [float(np.ptp(t[d, 0])) if d.any() else 0.0 for t, d in zip(a, down)]
    widths = [float(np.ptp(t[d, 1])) if d.any() else 0.0 for t, d in zip(a, down)]
    table = table_height(a)
    speed = np.linalg.norm(np.diff(a, axis=1), axis=2) / ds.dt
    per_class = {c: ds.labels.count(c) for c in ds.classes}
    return {
        "trajectories": len(ds),
        "steps": ds.steps,
        "dt": ds.dt,
        "duration_s": (ds.steps - 1) * ds.dt,
        "classes": ds.classes,
        "n_classes": len(ds.classes),
        "demos_per_class": per_class,
        "bounds": {"min": a.reshape(-1, 3).min(0).round(4).tolist(), "max": a.reshape(-1, 3).max(0).round(4).tolist()},
        "table_z": round(float(np.median(table)), 4),
        "letter_height_m": {
            "min": round(min(heights), 4),
            "mean": round(float(np.mean(heights)), 4),
            "max": round(max(heights), 4),
        },
        "letter_width_m": {"min": round(min(widths), 4), "mean": round(float(np.mean(widths)), 4), "max": round(max(widths), 4)},
        "start_lift_m": round(float(np.mean(a[:, 0, 2] - table)), 4),
        "end_lift_m": round(float(np.mean(a[:, -1, 2] - table)), 4),
        "pen_down_fraction": round(float(down.mean()), 3),
        "mean_speed_m_s": round(float(speed.mean()), 4),
        "max_speed_m_s": round(float(speed.max()), 4),
        "metadata": ds.metadata,
    }


@app.command()
def show(
    src: SourceArg,
    out_png: Annotated[Path, typer.Option("--out", "-O", help="PNG file to write.")] = Path("letters.png"),
    letters: LettersOpt = None,
    overlay: Annotated[
        Optional[str], typer.Option(help="A second dataset drawn on the same axes (e.g. generated vs training).")
    ] = None,
    title: Annotated[Optional[str], typer.Option(help="Figure title (default: the source).")] = None,
):
    """Draw every trajectory to a PNG, one panel per class, seen from above and upright.

    Bold: pen on the table; faint: pen up; dot: start.  All panels share one scale.

    Example: [bold]cernet data show builtin --out docs/alphabet.png[/]
    """
    from cernet_cli.report.figures import plot_letters

    with friendly_errors():
        check_output_file(out_png)  # before the work: a device or FIFO is refused, never replaced
        ds = load_source(src, letters=letters)
        ov = load_source(overlay, letters=letters) if overlay else None
        path = plot_letters(ds, out_png, title=title if title is not None else src, overlay=ov, labels=(src, overlay or ""))
        console.print(f"wrote {escape(str(path))} ({len(ds)} trajectories, {len(ds.classes)} classes)")


@app.command()
def info(
    src: SourceArg,
    json_out: Annotated[
        Optional[Path], typer.Option("--json", help="Write the summary as JSON here ('-': print it).", callback=_check_json_path)
    ] = None,
):
    """Describe a dataset: K, T, dt, classes, demos per class, bounds, sizes, speed.

    Also the table height, the pen lifts at start and end, and the metadata.

    Example: [bold]cernet data info builtin --json -[/]
    """
    with friendly_errors():
        d = describe(load_source(src))
        if json_out is not None and str(json_out) == "-":
            out.print_json(json_text(d, None))
            return
        from rich.table import Table

        t = Table(title=escape(str(src)), show_header=False)
        lo, hi = d["bounds"]["min"], d["bounds"]["max"]
        per = sorted(set(d["demos_per_class"].values()))
        rows = [
            ("trajectories (K)", str(d["trajectories"])),
            ("steps (T)", f"{d['steps']} at dt = {d['dt']:g} s ({d['duration_s']:.2f} s)"),
            ("classes", f"{d['n_classes']}: {' '.join(d['classes'])}"),
            ("demos per class", "-".join(map(str, (per[0], per[-1]))) if len(per) > 1 else str(per[0])),
            ("x range (m)", f"{lo[0]:.3f} .. {hi[0]:.3f}"),
            ("y range (m)", f"{lo[1]:.3f} .. {hi[1]:.3f}"),
            ("z range (m)", f"{lo[2]:.3f} .. {hi[2]:.3f} (table {d['table_z']:.3f})"),
            ("letter height (m)", "{min:.3f} / {mean:.3f} / {max:.3f} (min/mean/max)".format(**d["letter_height_m"])),
            ("letter width (m)", "{min:.3f} / {mean:.3f} / {max:.3f}".format(**d["letter_width_m"])),
            ("pen lift start/end (m)", f"{d['start_lift_m']:.3f} / {d['end_lift_m']:.3f}"),
            ("speed mean/max (m/s)", f"{d['mean_speed_m_s']:.3f} / {d['max_speed_m_s']:.3f}"),
            ("metadata", json_text(d["metadata"], None)),
        ]
        for k, v in rows:
            t.add_row(k, escape(v))
        out.print(t)
        write_json(json_out, d)


def import_target(out_npz: Path, src: str) -> Path:
    """The file ``data import`` writes, checked before any work: ``--out DIR`` is DIR/<source
    name>.npz; a file name gets .npz as ``save_dataset`` adds it.  A device, FIFO or socket (or a
    symlink to one) is refused, never replaced or written beside (``--out /dev/full``)."""
    if out_npz.is_dir():  # --out DIR: DIR/<source name>.npz, inside it
        out_npz = out_npz / (Path(src.rstrip("/")).stem + ".npz")
    check_output_file(out_npz)
    if out_npz.suffix != ".npz":
        final = out_npz.with_suffix(out_npz.suffix + ".npz") if out_npz.suffix else out_npz.with_suffix(".npz")
        check_output_file(final)
    return out_npz


@app.command("import")
def import_(
    src: Annotated[
        str,
        typer.Argument(
            help="A raw (K, T, 3) .npy (labels a-z in order), a PbDlib 2Dletters folder, "
            "a $1 gesture log folder (xml_logs, one subject's or one speed's), "
            "a LeRobot v3.0/v2.1 dataset folder, or a .npz."
        ),
    ],
    out_npz: Annotated[Path, typer.Option("--out", "-O", help="The cernet .npz dataset to write.")],
    fmt: Annotated[
        Format,
        typer.Option(
            "--format",
            "-f",
            help="What SRC is (auto: a folder with meta/info.json is LeRobot, one with .xml files "
            "(or sNN/speed/*.xml) $1 gesture logs, another folder PbDlib, a file is read by its content).",
        ),
    ] = Format.auto,
    letters: Annotated[
        Optional[str], typer.Option("--letters", "-l", help="Only these classes: 'abc', or names: 'arrow,check'.")
    ] = None,
    subject: Annotated[
        Optional[str], typer.Option("--subject", help="$1 logs: only these subjects, e.g. 's05,s07' (or '5,7').")
    ] = None,
    speed: Annotated[
        Optional[str], typer.Option("--speed", help="$1 logs: only these speeds: slow, medium, fast (e.g. 'medium').")
    ] = None,
    takes: Annotated[
        Optional[str], typer.Option("--takes", help="$1 logs: only these take numbers, e.g. '1-3' or '1,4-6'.")
    ] = None,
    steps: Annotated[
        Optional[int],
        typer.Option(
            help="PbDlib/$1/builtin/LeRobot: resample to this many steps (default 100; "
            "LeRobot: the episodes' length when they all have one).",
            min=10,
            max=RANGES["steps"][1],
        ),
    ] = None,
    ee_key: Annotated[
        Optional[str], typer.Option("--ee-key", help="LeRobot: the (x, y, z) feature in metres (default observation.ee_pos).")
    ] = None,
    urdf: Annotated[Optional[Path], typer.Option(help="LeRobot: compute the tip from observation.state with this URDF.")] = None,
    tip_frame: Annotated[
        Optional[str], typer.Option("--tip-frame", help="LeRobot with --urdf: the URDF frame of the end effector.")
    ] = None,
    degrees: Annotated[bool, typer.Option("--degrees", help="LeRobot with --urdf: the joint states are in degrees.")] = False,
    label_key: Annotated[
        Optional[str], typer.Option("--label-key", help="LeRobot: labels from this episode or frame column, not the tasks.")
    ] = None,
    json_out: Annotated[
        Optional[Path], typer.Option("--json", help="Write a summary (JSON) here.", callback=_check_json_path)
    ] = None,
):
    """Convert a raw .npy, a PbDlib folder, $1 gesture logs or a LeRobot dataset into a cernet .npz dataset.

    The .npz holds trajectories (K, T, 3) float32 metres, labels, dt and JSON metadata (and joints,
    commands and timestamps where the source has them).  See docs/lerobot.md.

    $1 unistroke logs (sNN/speed/<gesture>NN.xml): each take resampled in time from its stamps,
    placed on the table like the PbDlib letters, labelled by its gesture; each keeps its subject,
    speed, take number and wall-clock time.  A broken or hostile file is skipped with one line
    naming it and the rest of the folder imports (nothing is written when no take imports).
    See docs/inference.md.

    Example: [bold]cernet data import ../shared/data/reachy_alphabet_26x100x3.npy --out data/reachy.npz[/]
    Example: [bold]cernet data import ../shared/data/pbdlib_2Dletters --out data/pbdlib.npz[/]
    Example: [bold]cernet data import ../shared/data/dollar_unistroke/xml_logs --subject s05 --speed medium --takes 1-3 --out data/s05.npz[/]
    Example: [bold]cernet data import my_lerobot_ds --urdf arm.urdf --tip-frame tip --out data/mine.npz[/]
    """
    from cernet_cli.data.dataset import save_dataset

    opts = {"ee_key": ee_key, "urdf": urdf, "tip_frame": tip_frame, "label_key": label_key, "degrees": degrees}
    with friendly_errors():
        out_npz = import_target(out_npz, src)
        ds = load_source(src, fmt, letters, steps, lerobot=opts, dollar={"subjects": subject, "speeds": speed, "takes": takes})
        print_skipped(ds.metadata.get("skipped") or [], Path(src) if Path(src).is_dir() else Path(src).parent)
        path = save_dataset(ds, out_npz)
        console.print(escape(f"wrote {path}: {len(ds)} trajectories x {ds.steps} steps, classes {classes_text(ds.classes)}"))
        write_json(
            json_out,
            {"out": str(path), "trajectories": len(ds), "steps": ds.steps, "classes": ds.classes, "metadata": ds.metadata},
        )


def print_skipped(skipped: list[dict], root: Path, shown: int = 20) -> None:
    """One yellow line per file an importer refused (the first ``shown``; ``file`` is relative to
    ``root``), then how many in all."""
    for s in skipped[:shown]:
        console.print(f"[yellow]skipped {escape(str(root / str(s['file'])))}: {escape(str(s['why']))}[/]", soft_wrap=True)
    if len(skipped) > shown:
        console.print(f"[yellow]... and {len(skipped) - shown} more[/]")
    if skipped:
        console.print(f"[yellow]{len(skipped)} file(s) skipped; the rest imported[/]")


@app.command("export")
def export(
    src: SourceArg,
    out_dir: Annotated[Path, typer.Option("--out", "-O", help="The folder to write (new or empty).")],
    fmt: Annotated[ExportFormat, typer.Option("--format", "-f", help="The format to write.")] = ExportFormat.lerobot,
    letters: LettersOpt = None,
    robot_type: Annotated[
        Optional[str], typer.Option("--robot-type", help="info.json's robot_type (default: the dataset's robot).")
    ] = None,
    json_out: Annotated[
        Optional[Path], typer.Option("--json", help="Write a summary (JSON) here.", callback=_check_json_path)
    ] = None,
):
    """Write a dataset (a recording, a generation's steps.npz, ...) as a LeRobotDataset v3.0 folder.

    One episode per trajectory, its task the class; observation.ee_pos, and observation.state,
    action and observation.sample_time where recorded.  The Rerun viewer opens the folder.

    Example: [bold]cernet data export data/demonstrations.npz --format lerobot --out lerobot/letters[/]
    """
    from cernet_cli.data.lerobot import export_lerobot

    with friendly_errors():
        check_output_dir(out_dir)  # before the work: a folder (a device, FIFO or file is refused)
        ds = load_source(src, letters=letters)
        path = export_lerobot(ds, out_dir, robot_type=robot_type)
        extra = [k for k in ("joints", "commands", "timestamps") if getattr(ds, k) is not None]
        console.print(
            f"wrote {path}: {len(ds)} episodes x {ds.steps} frames, {len(ds.classes)} tasks"
            + (f" (with {', '.join(extra)})" if extra else "")
        )
        write_json(
            json_out,
            {
                "out": str(path),
                "format": fmt.value,
                "episodes": len(ds),
                "frames": ds.steps,
                "tasks": ds.classes,
                "extras": extra,
            },
        )
