"""What every command shares: options, the console, one readable error message."""

from __future__ import annotations

import enum
import json
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape

from cernet_cli.report.markdown import json_default

console = Console(stderr=True)
out = Console()


class Device(str, enum.Enum):
    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


def resolve_device(d: "Device | str") -> str:
    import torch
    d = d.value if isinstance(d, Device) else d
    if d == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if d == "cuda" and not torch.cuda.is_available():
        raise typer.BadParameter("--device cuda but torch sees no GPU here; use --device cpu")
    return d


ThreadsOpt = Annotated[Optional[int], typer.Option(
    "--threads", min=1, help="CPU threads for torch. Default: 1, or all free cores for a large batch (e.g. F x 10 seeds) "
                             "on an otherwise idle machine; intra-op threads on a busy machine only wait for each other "
                             "(10-19x slower measured). OMP_NUM_THREADS / CERNET_THREADS also set it.")]
JsonOpt = Annotated[Optional[Path], typer.Option("--json", help="Write a machine-readable summary (JSON) here.")]
DeviceOpt = Annotated[Device, typer.Option(help="Where to compute: auto picks a GPU when torch sees one.")]
ModelOpt = Annotated[Path, typer.Option("--model", "-m", help="A run folder from `cernet train` (its best seed) or a .safetensors checkpoint.")]
SeedSelOpt = Annotated[Optional[int], typer.Option("--model-seed", help="Which seed of a run folder (default: the lowest-loss one).")]
BackendOpt = Annotated[str, typer.Option("--backend", "-b", help="Robot or simulator (see `cernet backends`).")]
BackendOptsOpt = Annotated[Optional[list[str]], typer.Option("--backend-opt", "-o", help="Backend option key=value (repeatable), e.g. -o host=127.0.0.1.")]


def letters_or_all(mem, letters: str | None) -> list[str]:
    """``--letters``: 'abc' (single-character classes) or 'a,b,c'; default every class of the model.
    Unknown letters: one clear error naming the model's classes."""
    if not letters:
        return list(mem.classes)
    labels = list(dict.fromkeys(letters)) if all(len(c) == 1 for c in mem.classes) else letters.split(",")
    mem.class_ids(labels)
    return labels


def write_json(path: Path | None, data) -> None:
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=json_default) + "\n")
    console.print(f"[dim]wrote {escape(str(path))}[/]")



def user_errors():
    """Exception types that are the user's to fix: shown as one line, exit code 2."""
    from cernet_cli.data.dataset import DatasetError
    from cernet_cli.model.checkpoint import CheckpointError
    from cernet_cli.robot.backend import BackendError
    return (DatasetError, CheckpointError, BackendError, FileNotFoundError, ValueError)


@contextmanager
def friendly_errors():
    try:
        yield
    except KeyboardInterrupt:
        console.print("[yellow]interrupted[/]")
        raise typer.Exit(130)
    except typer.Exit:
        raise
    except user_errors() as e:
        console.print(f"[bold red]error:[/] {escape(str(e))}", soft_wrap=True)
        raise typer.Exit(2)


RerunOpt = Annotated[str, typer.Option("--rerun", help="Watch it live in Rerun: off | save:PATH.rrd | spawn | "
                                                      "connect[:URL] | serve[:PORT] (see docs/rerun.md).")]
