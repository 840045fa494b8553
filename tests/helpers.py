"""Small datasets and models shared by several test modules (import as ``from helpers import ...``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cernet_cli.data.dataset import Dataset

PAPER_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "reachy_alphabet_26x100x3.npy"


def toy_dataset(K: int = 3, T: int = 30) -> Dataset:
    """K smooth closed-ish curves of T steps (metres), letters a, b, c, ..."""
    t = np.linspace(0, 1, T)
    trajs = np.stack(
        [
            np.stack(
                [0.3 + 0.05 * np.cos(2 * np.pi * (k + 1) * t), 0.15 + 0.05 * np.sin(2 * np.pi * t * (k + 1)), -0.4 + 0.01 * t], -1
            )
            for k in range(K)
        ]
    )
    return Dataset(trajs, list("abc"[:K]), 0.05, {"source": "toy"})


def train_paper_aco(root: Path, epochs: int) -> Dataset:
    """Preset D trained briefly (lr 1e-2) on the paper's letters a, c, o into ``root/model``, from
    the data saved as ``root/train.npz`` (the model stores its path and hash); returns that dataset."""
    from cernet_cli.data.dataset import import_raw_npy, save_dataset
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    torch.set_num_threads(1)
    ds = import_raw_npy(PAPER_DATA).select("aco")
    ds.metadata["source"] = str(root / "train.npz")
    f = save_dataset(ds, root / "train.npz")
    train(
        TrainConfig(preset="D", epochs=epochs, save_every=None, rule=BPTTConfig(lr=1e-2)), str(f), out=root / "model"
    )  # the file: its path is stored
    return ds


def nan_epochs(monkeypatch, bad) -> dict:
    """The bptt rule's loss is NaN at its k-th full-batch epoch (1-based) for every k with ``bad(k)``;
    returns the counter ({"k": epochs so far}: set it to 0 to start counting again)."""
    import cernet_cli.training.rules.bptt as B

    real, n = B.bptt_epoch, {"k": 0}

    def epoch(*a, **kw):
        n["k"] += 1
        loss = real(*a, **kw)
        return torch.full_like(loss, float("nan")) if bad(n["k"]) else loss

    monkeypatch.setattr(B, "bptt_epoch", epoch)
    return n
