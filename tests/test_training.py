"""Training: lowest-loss checkpoint kept, seeds batched exactly, checkpoints safe to load."""

import json
import os

import numpy as np
import pytest
import torch
from helpers import toy_dataset

from cernet_cli.model.checkpoint import CheckpointError, Scaler
from cernet_cli.model.memory import load_model
from cernet_cli.training.config import BPTTConfig, TrainConfig
from cernet_cli.training.loop import train


def test_training_reduces_loss_and_keeps_the_best_epoch(tmp_path):
    ds = toy_dataset()
    res = train(TrainConfig(preset="A", seeds=2, epochs=60, rule=BPTTConfig(lr=1e-2)), ds, out=tmp_path)
    h = res.history
    assert h.shape == (60, 2)
    assert (h[-1] < 0.5 * h[0]).all()
    for i in range(2):
        assert res.best_epoch[i] == int(np.argmin(h[:, i]))
        assert res.min_loss[i] == pytest.approx(float(h[:, i].min()))
    meta = json.loads((tmp_path / "seed_01.json").read_text())
    assert meta["best_epoch"] == res.best_epoch[1] and len(meta["loss_history"]) == 60
    assert meta["classes"] == ["a", "b", "c"]
    # the saved weights are the best epoch's: re-evaluating them gives the min loss
    mem = load_model(tmp_path, seed=1)
    x = torch.as_tensor(mem.to_norm(ds.trajectories.astype(np.float64)), dtype=torch.float32).unsqueeze(0)
    _, terms, _ = mem.net(mem.one_hot(ds.labels).unsqueeze(0), x)
    assert float(terms.mean().detach()) == pytest.approx(res.min_loss[1], rel=1e-4)
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["params"] == 4003 - 23 * 50 and run["best_seed"] in (0, 1)
    assert run["lr"] == 1e-2 and run["activation"] == "tanh"  # what a rerun/--reuse compares


def test_batched_seeds_equal_single_runs(tmp_path):
    ds = toy_dataset()
    both = train(TrainConfig(preset="D", seeds=[3, 4], epochs=15), ds)
    alone = train(TrainConfig(preset="D", seeds=[4], epochs=15), ds)
    np.testing.assert_allclose(both.history[:, 1], alone.history[:, 0], rtol=2e-4)


def test_fast_bptt_matches_autograd_training():
    ds = toy_dataset()
    a = train(TrainConfig(preset="D", seeds=2, epochs=10, rule=BPTTConfig(autograd=True)), ds)
    b = train(TrainConfig(preset="D", seeds=2, epochs=10, rule=BPTTConfig(autograd=False)), ds)
    np.testing.assert_allclose(a.history, b.history, rtol=1e-4)


def test_scaler_maps_to_plus_minus_0_9():
    x = np.array([[[0.1, 0.2, -0.4], [0.3, 0.25, -0.38]]])
    s = Scaler.fit(x)
    z = s.to_norm(x)
    assert z.min() == pytest.approx(-0.9) and z.max() == pytest.approx(0.9)
    np.testing.assert_allclose(s.from_norm(z), x)


def test_model_predicts_in_metres(tmp_path):
    ds = toy_dataset()
    train(TrainConfig(preset="A", seeds=1, epochs=200, rule=BPTTConfig(lr=1e-2)), ds, out=tmp_path)
    mem = load_model(tmp_path)
    gen = mem.open_loop(["a", "b"], steps=30)
    assert gen.shape == (2, 30, 3)
    assert np.median(np.abs(gen[..., 2] + 0.4)) < 0.02  # near the table, in metres
    step = mem.start(["a"])
    x0 = step.predict()
    rec = step.observe(ds.trajectories[0, 0][None])
    np.testing.assert_allclose(rec.x, x0)
    assert rec.layer_error.shape == (1, 1)
    with pytest.raises(ValueError, match="unknown class"):
        mem.start(["z"])


def test_interrupt_keeps_best_checkpoint(tmp_path):
    ds = toy_dataset()

    def stop(done, loss, best):
        if done == 7:
            raise KeyboardInterrupt

    res = train(TrainConfig(preset="A", seeds=1, epochs=100), ds, out=tmp_path, progress=stop)
    assert res.interrupted and res.epochs_done == 7
    meta = json.loads((tmp_path / "seed_00.json").read_text())
    assert meta["epochs_done"] == 7 and len(meta["loss_history"]) == 7
    load_model(tmp_path)


@pytest.fixture()
def run_dir(tmp_path):
    train(TrainConfig(preset="A", seeds=1, epochs=3), toy_dataset(), out=tmp_path)
    return tmp_path


def test_truncated_weights_give_one_clear_error(run_dir):
    f = run_dir / "seed_00.safetensors"
    f.write_bytes(f.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_model(f)


def test_garbage_config_gives_one_clear_error(run_dir):
    (run_dir / "seed_00.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="readable"):
        load_model(run_dir / "seed_00.safetensors")


def test_mismatched_config_gives_one_clear_error(run_dir):
    meta = json.loads((run_dir / "seed_00.json").read_text())
    meta["model"]["nodes"] = [60]
    (run_dir / "seed_00.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="do not match"):
        load_model(run_dir / "seed_00.safetensors")


def test_missing_model_and_seed(run_dir, tmp_path):
    with pytest.raises(CheckpointError, match="no such model"):
        load_model(tmp_path / "nope")
    with pytest.raises(CheckpointError, match="no checkpoint for seed 5"):
        load_model(run_dir, seed=5)
    os.remove(run_dir / "seed_00.json")
    with pytest.raises(CheckpointError, match="missing"):
        load_model(run_dir / "seed_00.safetensors")


def test_the_rules_live_in_training_rules_one_file_each_and_train_in_the_loop():
    import importlib

    import cernet_cli
    from cernet_cli.training import loop
    from cernet_cli.training.rules.bptt import BPTTRule
    from cernet_cli.training.rules.release import ReleaseRule, ReleaseRun

    assert cernet_cli.train is loop.train and all(hasattr(c, "epoch") for c in (BPTTRule, ReleaseRun, ReleaseRule))
    for old in ("bptt_adam", "release", "release_run"):  # their old homes are gone, no re-export
        with pytest.raises(ImportError):
            importlib.import_module(f"cernet_cli.training.{old}")
