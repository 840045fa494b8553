"""A run folder of ``cernet train`` read back: ``Run`` (one preset, several seeds) and ``load_run``.

Training writes the folder (``training/loop.py``: ``seed_NN.safetensors`` + ``seed_NN.json`` per
seed, ``run.json``); the evaluation (``experiments/tables.py``, ``experiments/physics.py``) and its
loss figure (``report/figures.py``) read it through ``load_run``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cernet_cli import constants as K
from cernet_cli import readers
from cernet_cli.data.dataset import DatasetError
from cernet_cli.run_layout import RUN_JSON, seed_configs
from cernet_cli.training.config import current_names, stored_rule_name


@dataclass
class Run:
    """One run folder of ``cernet train``: one preset, several seeds."""

    path: Path
    preset: str  # preset id (A-F) or the folder name for custom models
    name: str
    nodes: list[int]
    seeds: list[int]
    min_loss: list[float]
    best_epoch: list[int]
    histories: list[np.ndarray] = field(repr=False)
    params: int = 0
    summary: dict = field(default_factory=dict, repr=False)

    @property
    def is_multi(self) -> bool:
        return len(self.nodes) > 1

    @property
    def rule(self) -> str:
        """The rule that trained it ("bptt" | "release"), from run.json (bptt without one)."""
        rule = (self.summary.get("config") or {}).get("rule") if isinstance(self.summary.get("config"), dict) else None
        name = rule.get("name") if isinstance(rule, dict) else self.summary.get("rule")
        return stored_rule_name(name) if isinstance(name, str) else "bptt"


SEED_FIELDS = {
    "min_loss": "number",
    "model": "dict",
    "seed": ("int", 0),
    "best_epoch": ("int", -1),
    "loss_history": ("list", []),
}  # what load_run uses of a seed_NN.json


def load_run(path: str | Path) -> Run:
    """Read a run folder (``seed_NN.json`` of every seed; ``run.json`` when present)."""
    from cernet_cli.model.network import ModelConfig, n_params

    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: not a run folder (give folders written by `cernet train --out DIR`)")
    metas = []
    for p in seed_configs(path):  # never a seed_NN.recognition.json
        try:
            m = readers.fields(readers.read_json(p, "checkpoint config"), str(p), SEED_FIELDS)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise DatasetError(f"{p}: not a readable checkpoint config ({str(e)[:200]})") from None
        if not p.with_suffix(".safetensors").exists():
            raise DatasetError(f"{p}: its weights {p.with_suffix('.safetensors').name} are missing")
        metas.append(m)
    if not metas:
        raise FileNotFoundError(f"{path}: no seed_*.json / seed_*.safetensors checkpoints in this folder")
    try:
        cfg = ModelConfig(**metas[0]["model"])
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{path}: seed config has an invalid model ({str(e)[:200]})") from None
    for m in metas[1:]:
        if m["model"].get("nodes") != metas[0]["model"].get("nodes"):
            raise DatasetError(f"{path}: the seeds have different layer sizes; one run folder must hold one preset")
    summary = {}
    if (path / RUN_JSON).exists():
        try:
            summary = current_names(readers.read_json(path / RUN_JSON, "run summary"))  # an older run: today's names
        except ValueError:
            summary = {}
    pid = cfg.preset or path.name
    name = K.PRESETS[pid].name if pid in K.PRESETS else "custom"
    return Run(
        path,
        pid,
        name,
        list(cfg.nodes),
        [int(m.get("seed", i)) for i, m in enumerate(metas)],
        [float(m["min_loss"]) for m in metas],
        [int(m.get("best_epoch", -1)) for m in metas],
        [np.asarray(m.get("loss_history", []), dtype=float) for m in metas],
        n_params(cfg),
        summary,
    )
