"""Resuming a run from its last checkpoint, so that a kill loses at most one checkpoint interval.

Every ``save_every`` epochs, and when Ctrl-C / SIGTERM stops it, ``train`` writes beside the
per-seed checkpoints (which hold the *best* weights, all a user needs) the state it would need
to go on:

  resume.safetensors   tensors: the current weights, the optimizer's moments, the best-so-far
                       weights and the loss histories (so nothing is rounded through JSON)
  resume.json          the epoch reached, the optimizer's step count, the wall time so far and
                       the run's settings (model, seeds, epochs, rule, rates, schedules, data hash)

``train(..., resume=True)`` (``cernet train --resume``, and ``cernet sweep`` for its unfinished
runs) loads them, refuses when a setting differs, and continues from the next epoch; since
training is deterministic the continued run equals the uninterrupted one epoch for epoch.  A run
that finishes removes them.  The JSON is written last: it names the epoch of the tensors, so a
kill between the two writes leaves the previous pair or a mismatch that is refused, never a mix.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from safetensors import safe_open

from cernet_cli import readers
from cernet_cli.files import atomic_write, json_plain, write_json
from cernet_cli.run_layout import RESUME_META as META_FILE
from cernet_cli.run_layout import RESUME_STATE as STATE_FILE
from cernet_cli.training.config import current_names

FORMAT = "cernet-resume/1"
RESUME_FIELDS = {
    "format": "str",
    "epoch": ("int", readers.REQUIRED, 0),
    "meta": ("dict", {}),
    "settings": ("dict", {}),
    "meta.adam_step": ("number", 0.0, 0),
    "meta.wall_s": ("number", 0.0, 0),
    "meta.adam_t": ("int", 0, 0),
}  # what load_state uses


class ResumeError(ValueError):
    """Nothing to resume, or a state written by a different run; the message says which."""


def _plain(v):
    """Settings as their JSON holds them (tuples -> lists, floats exact, NaN -> None; what JSON
    cannot hold as its text), so that two runs compare equal."""
    return json_plain(v, unknown=str)


def has_state(out: str | Path | None) -> bool:
    return out is not None and (Path(out) / META_FILE).exists()


def save_state(out: Path | None, epoch: int, tensors: dict[str, torch.Tensor], meta: dict, settings: dict) -> None:
    """Write the state after ``epoch`` epochs (tensors first, then the JSON that names them)."""
    if out is None:
        return
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    flat = {k: v.detach().to("cpu").contiguous().clone() for k, v in tensors.items()}
    from cernet_cli.model.checkpoint import save_tensors

    atomic_write(out / STATE_FILE, lambda tmp: save_tensors(flat, tmp, {"epoch": str(epoch)}))
    doc = {"format": FORMAT, "epoch": int(epoch), "meta": _plain(meta), "settings": _plain(settings)}
    write_json(out / META_FILE, doc, indent=1, unknown=str, own=True)


def load_state(out: str | Path, settings: dict) -> tuple[int, dict[str, torch.Tensor], dict]:
    """(epoch, tensors, meta) of the run in ``out``; ResumeError when absent, damaged or not this run."""
    out = Path(out)
    if not (out / META_FILE).exists():
        raise ResumeError(f"{out} holds no resume state ({META_FILE}): nothing to resume")
    doc = readers.fields(
        readers.read_json(out / META_FILE, "resume state", error=ResumeError), str(out / META_FILE), RESUME_FIELDS, ResumeError
    )
    if doc.get("format") != FORMAT:
        raise ResumeError(f"{out / META_FILE} is not a cernet resume state (format {doc.get('format')!r})")
    # a state an older cernet wrote reads in today's names (the release rule stored as "reference")
    diff = differences(current_names(doc.get("settings", {})), _plain(settings))
    if diff:
        raise ResumeError(
            f"the run in {out} was started with other settings ({'; '.join(diff[:4])}): "
            "resume it with the same options, or start a new run"
        )
    try:
        with safe_open(str(readers.check_regular(out / STATE_FILE, "resume state", ResumeError)), "pt") as fh:
            tagged = (fh.metadata() or {}).get("epoch")
            tensors = {k: fh.get_tensor(k) for k in fh.keys()}
    except ResumeError:
        raise
    except Exception as e:  # noqa: BLE001 -- any damage reads the same
        raise ResumeError(f"{out / STATE_FILE} cannot be read ({type(e).__name__}): start the run again") from None
    if tagged != str(doc["epoch"]):
        raise ResumeError(
            f"{out}: the resume tensors (epoch {tagged}) and {META_FILE} (epoch {doc['epoch']}) "
            "disagree (a write was cut short): start the run again"
        )
    return int(doc["epoch"]), tensors, doc.get("meta", {})


def differences(saved: dict, now: dict, prefix: str = "") -> list[str]:
    """'key: saved -> now' for every setting that differs (nested dicts walked)."""
    out = []
    for k in sorted(set(saved) | set(now)):
        a, b = saved.get(k), now.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += differences(a, b, f"{prefix}{k}.")
        elif not _same(a, b):
            out.append(f"{prefix}{k}: {a!r} -> {b!r}")
    return out


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def clear_state(out: str | Path | None) -> None:
    """A finished run needs no resume state."""
    if out is None:
        return
    for name in (META_FILE, STATE_FILE):  # the JSON first: without it the tensors are never read
        try:
            (Path(out) / name).unlink()
        except FileNotFoundError:
            pass


# --- what each rule keeps ------------------------------------------------------------------------
def torch_adam_tensors(opt: torch.optim.Adam, names: list[str]) -> tuple[dict[str, torch.Tensor], float]:
    """The moments of a torch Adam over parameters ``names`` (in the optimizer's order) and its step."""
    tensors, step = {}, 0.0
    params = opt.param_groups[0]["params"]
    for name, p in zip(names, params):
        st = opt.state.get(p)
        if not st:
            continue
        tensors[f"adam.exp_avg.{name}"] = st["exp_avg"]
        tensors[f"adam.exp_avg_sq.{name}"] = st["exp_avg_sq"]
        step = float(st["step"])
    return tensors, step


def restore_torch_adam(opt: torch.optim.Adam, names: list[str], tensors: dict[str, torch.Tensor], step: float) -> None:
    params = opt.param_groups[0]["params"]
    state = {}
    for i, (name, p) in enumerate(zip(names, params)):
        if f"adam.exp_avg.{name}" not in tensors:
            continue
        state[i] = {
            "step": torch.tensor(float(step)),
            "exp_avg": tensors[f"adam.exp_avg.{name}"].to(p.device, p.dtype),
            "exp_avg_sq": tensors[f"adam.exp_avg_sq.{name}"].to(p.device, p.dtype),
        }
    sd = opt.state_dict()
    sd["state"] = state
    opt.load_state_dict(sd)


def copy_into(
    dst: list[torch.Tensor] | dict[str, torch.Tensor], tensors: dict[str, torch.Tensor], prefix: str, names: list[str]
) -> None:
    """Copy ``tensors[prefix + name]`` into the tensors of ``dst`` (a list in ``names`` order or a dict)."""
    targets = [dst[n] for n in names] if isinstance(dst, dict) else list(dst)
    with torch.no_grad():
        for name, t in zip(names, targets):
            src = tensors.get(prefix + name)
            if src is None or tuple(src.shape) != tuple(t.shape):
                raise ResumeError(
                    f"the resume state has no tensor {prefix + name} of shape {tuple(t.shape)}: start the run again"
                )
            t.copy_(src.to(t.device, t.dtype))
