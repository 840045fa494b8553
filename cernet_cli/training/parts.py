"""What both training rules build a run from (``training/rules/``): the run's data, best-so-far,
checkpoints and the result.

``RunData`` is the dataset of one run (augmented when the config says so), its scaled
trajectories and one-hot classes and the identity of the data (run.json's "data" block);
``BestSoFar`` keeps each seed's lowest loss, its epoch and weights; ``write_checkpoints`` writes
one checkpoint per seed; ``TrainResult`` is what ``training.loop.train`` returns.  The loop that
runs a rule over its epochs is ``training/loop.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from cernet_cli.data.dataset import Dataset
from cernet_cli.model.checkpoint import MAX_PARAMS, Scaler, save_checkpoint
from cernet_cli.model.network import CERNet, ModelConfig, n_params
from cernet_cli.run_layout import seed_checkpoint
from cernet_cli.training.config import TrainConfig, resume_key
from cernet_cli.training.resume import copy_into


@dataclass
class TrainResult:
    out: Path | None
    config: ModelConfig
    seeds: list[int]
    min_loss: list[float]
    best_epoch: list[int]
    epochs_done: int
    wall_s: float
    interrupted: bool = False
    history: np.ndarray = field(default=None, repr=False)  # (epochs, seeds)
    lr: float | None = None
    truncate: int | None = None
    augment: dict | None = None  # what augmentation trained on (data.augment)
    resumed_from: int | None = None  # epochs already done when this call resumed the run
    went_back_at: list[list[int]] | None = None  # per seed, the epochs it went back to its best (recover)

    @property
    def best_seed(self) -> int:
        return self.seeds[int(np.argmin(self.min_loss))]

    def summary(self) -> dict:
        return {
            "preset": self.config.preset,
            "nodes": self.config.nodes,
            "tau": self.config.tau,
            "alpha": self.config.alpha,
            "activation": self.config.activation,
            "lr": self.lr,
            "truncate": self.truncate,
            "augment": self.augment,
            "params": n_params(self.config),
            "epochs": self.epochs_done,
            "wall_s": round(self.wall_s, 2),
            "epochs_per_s": round(self.epochs_done / max(self.wall_s, 1e-9), 3),
            "interrupted": self.interrupted,
            "resumed_from": self.resumed_from,
            "best_seed": self.best_seed,
            "out": str(self.out) if self.out else None,
            "seeds": [
                {
                    "seed": s,
                    "best_epoch": e,
                    "min_loss": l,
                    **({"went_back_at": self.went_back_at[i]} if self.went_back_at else {}),
                }
                for i, (s, e, l) in enumerate(zip(self.seeds, self.best_epoch, self.min_loss))
            ],
        }


def init_ensemble(cfg: ModelConfig, seeds: list[int]) -> CERNet:
    """An ensemble whose member i is exactly the network seed ``seeds[i]`` would give alone."""
    net = CERNet(cfg, len(seeds))
    with torch.no_grad():
        for i, s in enumerate(seeds):
            one = CERNet(cfg, 1, generator=torch.Generator().manual_seed(int(s)))
            for p, q in zip(net.parameters(), one.parameters()):
                p[i].copy_(q[0])
    return net


class BestSoFar:
    """Per seed: the lowest loss seen, its epoch, and the weights that gave it."""

    def __init__(self, params, epochs: int):
        self.params = params
        E = params[0].shape[0]
        self.weights = [p.detach().clone() for p in params]
        self.loss = np.full(E, np.inf)
        self.epoch = np.zeros(E, dtype=int)
        self.history = np.zeros((epochs, E), dtype=np.float32)

    def update(self, epoch: int, loss: np.ndarray, weights: list[torch.Tensor] | None = None) -> np.ndarray:
        """Record ``epoch``'s loss (E,); returns which seeds it improved (E,) bool.  The weights
        kept for it are the parameters now, or ``weights`` (copies of them taken when the epoch
        started, for a loss known only after the epoch's steps: mini-batches)."""
        self.history[epoch] = loss
        improved = loss < self.loss
        if improved.any():
            m = torch.as_tensor(improved, device=self.params[0].device)
            with torch.no_grad():
                for b, p in zip(self.weights, weights if weights is not None else self.params):
                    b[m] = p.detach()[m]
            self.loss[improved] = loss[improved]
            self.epoch[improved] = epoch
        return improved

    def state(self, names: list[str], done: int, history: str = "history") -> dict[str, torch.Tensor]:
        """Its part of a run's resume state (training/resume.py), weights keyed by parameter ``names``."""
        return {
            **{f"best.{n}": w for n, w in zip(names, self.weights)},
            "best.loss": torch.as_tensor(self.loss),
            "best.epoch": torch.as_tensor(self.epoch),
            history: torch.as_tensor(self.history[:done]),
        }

    def restore(self, tensors: dict[str, torch.Tensor], names: list[str], done: int, history: str = "history") -> None:
        copy_into(self.weights, tensors, "best.", names)
        self.loss[:] = tensors["best.loss"].numpy()
        self.epoch[:] = tensors["best.epoch"].numpy()
        self.history[:done] = tensors[history].numpy()


def write_checkpoints(
    out: Path | None,
    cfg: ModelConfig,
    seed_list: list[int],
    weights,
    info: dict,
    per_seed: Callable[[int], dict],
    extra: dict | None = None,
) -> None:
    """One checkpoint per seed in ``out``: ``weights`` (a list of ensemble tensors, in the network's
    parameter order) and ``info`` plus ``per_seed(i)`` as its metadata; ``extra``: more ensemble
    tensors by name (the take codes)."""
    if out is None:
        return
    snap = CERNet(cfg, len(seed_list))
    with torch.no_grad():
        for q, b in zip(snap.parameters(), weights):
            q.copy_(b.detach().cpu())
    for i, s in enumerate(seed_list):
        save_checkpoint(seed_checkpoint(out, s), snap, i, {**info, "seed": s, **per_seed(i)}, extra)


@dataclass
class RunData:
    """What every rule trains on: the dataset (augmented when the config says so), its scaler,
    the scaled trajectories ``x`` (1, B, T, D) and one-hot classes ``C`` (B, K), the identity of
    the data (run.json's "data" block) and the checkpoint metadata every seed shares."""

    ds: Dataset
    identity: dict
    scaler: Scaler
    x: torch.Tensor
    C: torch.Tensor
    cfg: ModelConfig
    seed_list: list[int]
    dtype: torch.dtype

    @classmethod
    def load(cls, config: TrainConfig, ds: Dataset, spec=None) -> RunData:
        """``ds`` loaded from ``spec`` (what the caller gave: a file, "builtin" or the Dataset; None: ``config.data``)."""
        from cernet_cli.compute import apply_threads

        # the file as given: the identity is that of the unaugmented data
        identity = data_identity(config.data if spec is None else spec, ds)
        if config.augment is not None:
            from cernet_cli.data.augment import augment_dataset

            ds = augment_dataset(ds, config.augment, config.augment_copies, config.augment_seed)
            identity["augment"] = ds.metadata.get("augment")
            identity["n"] = len(ds)  # what was trained on: the originals and their copies
        cfg = config.model_config(n_classes=len(ds.classes))
        seeds, dtype, device = config.seed_list(), getattr(torch, config.dtype), config.device
        threads = apply_threads(run_work(config, cfg.nodes, len(ds)), config.threads)
        if gradient_kernel(config) == "numba":  # the kernel's members on those threads, torch's own ops on one
            from cernet_cli.model.kernels import set_member_threads

            set_member_threads(threads)
            torch.set_num_threads(1)
        scaler = Scaler.fit(ds.trajectories)
        x = torch.as_tensor(scaler.to_norm(ds.trajectories.astype(np.float64)), dtype=dtype, device=device).unsqueeze(0)
        C = torch.nn.functional.one_hot(torch.as_tensor(ds.class_index, device=device), len(ds.classes)).to(dtype)
        return cls(ds, identity, scaler, x, C, cfg, seeds, dtype)

    def info(self) -> dict:
        """The checkpoint metadata of the data (each rule adds its "training" block)."""
        ds = self.ds
        return {
            "classes": ds.classes,
            "scaler": {"lo": self.scaler.lo, "hi": self.scaler.hi},
            "dt": ds.dt,
            "steps": ds.steps,
            "data": self.identity,
        }

    def settings(self, rule: str, config: dict, info: dict) -> dict:
        """What a resumed run must share with the stopped one (``training/resume.py`` compares it)."""
        return {
            "rule": rule,
            "model": self.cfg.to_dict(),
            "seeds": self.seed_list,
            "dtype": str(self.dtype),
            **info,
            "config": resume_key(config),
        }


class TrainingDiverged(ValueError):
    """The loss became NaN or infinite for every seed: the run is useless past that point."""


def _only(best: BestSoFar, keep: np.ndarray) -> BestSoFar:
    """The seeds of ``best`` that ever had a finite loss."""
    sub = BestSoFar.__new__(BestSoFar)
    m = torch.as_tensor(keep, device=best.weights[0].device)
    sub.params, sub.weights = best.params, [w[m] for w in best.weights]
    sub.loss, sub.epoch, sub.history = best.loss[keep], best.epoch[keep], best.history[:, keep]
    return sub


def saved_config(config: TrainConfig, identity: dict) -> dict:
    """The resolved config as run.json and the resume state hold it: ``data`` as the file trained
    on ("builtin" or its resolved path), whatever object the caller passed."""
    d = config.to_dict()
    d["data"] = "builtin" if identity["builtin"] else identity["path"] or d["data"]
    return d


def data_identity(spec, ds: Dataset) -> dict:
    """What the model remembers of its training data: the resolved file and a content hash of
    its trajectories (data/provenance.py finds the data again by them)."""
    from cernet_cli.data.dataset import content_hash

    path = getattr(ds, "path", None)
    if path is None and not isinstance(spec, Dataset) and str(spec) != "builtin":
        path = Path(spec)
    from cernet_cli.data.alphabet import builtin_alphabet

    builtin = (not isinstance(spec, Dataset) and str(spec) == "builtin") or (
        path is None
        and ds.metadata.get("source") == builtin_alphabet().metadata.get("source")
        and content_hash(ds) == content_hash(builtin_alphabet())
    )
    return {
        "source": "builtin" if builtin else ds.metadata.get("source"),
        "builtin": builtin,
        "path": str(Path(path).resolve()) if path is not None else None,
        "sha256": content_hash(ds),
        "n": len(ds),
    }


def gradient_kernel(config: TrainConfig) -> str:
    """What computes a run's gradients (BPTT) or pass (the release rule): "autograd" (BPTT's check),
    "numba" (model/bptt_numba.py) or "torch" (model/bptt.py, training/rules/release.py), from
    ``config.kernel`` (auto: numba for float32 on the CPU)."""
    from cernet_cli.model.kernels import numba_available
    from cernet_cli.training.config import ConfigError

    if getattr(config.rule, "autograd", False):
        return "autograd"
    fits = config.device == "cpu" and config.dtype == "float32"
    if config.kernel == "numba":
        if not fits:
            raise ConfigError(f"--kernel numba computes float32 on the CPU, not {config.dtype} on {config.device}")
        if not numba_available():
            raise ConfigError("--kernel numba needs numba: pip install numba (or --kernel torch)")
        return "numba"
    return "numba" if config.kernel == "auto" and fits and numba_available() else "torch"


def run_work(config: TrainConfig, nodes: list[int], sequences: int) -> int:
    """The size the thread policy (cernet_cli.compute) looks at for this run: units x sequences x
    seeds of one step; with the compiled kernel and several seeds at least ``LARGE_WORK``, since the
    kernel runs the seeds on parallel threads and a free second core halves an epoch at any size
    (bench/train_throughput.py; idle machine, 10 seeds: A 0.55x, D 0.50x, F 0.51x the time of one thread)."""
    from cernet_cli.compute import LARGE_WORK, model_work

    seeds = len(config.seed_list())
    work = model_work(nodes, seeds, sequences)
    if seeds > 1 and gradient_kernel(config) == "numba":
        work = max(work, LARGE_WORK)
    return work


def check_settings(cfg: ModelConfig, lr: float | None) -> None:
    """Refuse before training what can only train to NaN: a non-finite or non-positive rate,
    time constant or posterior rate, or a model too large to hold (``lr`` None: a rule without one)."""
    if lr is not None and not (np.isfinite(lr) and lr > 0):
        raise ValueError(f"learning rate must be a finite number > 0, got {lr}")
    if not all(np.isfinite(t) and t >= 1 for t in cfg.tau):
        raise ValueError(f"time constants tau must be finite and >= 1 step, got {list(cfg.tau)}")
    if not all(np.isfinite(a) and a >= 0 for a in cfg.alpha):
        raise ValueError(f"posterior rates alpha must be finite and >= 0, got {list(cfg.alpha)}")
    if n_params(cfg) > MAX_PARAMS:
        raise ValueError(f"{cfg.nodes}: {n_params(cfg):,} parameters is more than cernet trains ({MAX_PARAMS:,})")
