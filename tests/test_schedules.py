"""Training schedules: the learning rate and alpha each epoch are exactly the documented ones."""

import json
import math

import numpy as np
import pytest
import torch
from helpers import toy_dataset
from typer.testing import CliRunner

from cernet_cli.training import schedules
from cernet_cli.training.config import BPTTConfig, TrainConfig
from cernet_cli.training.loop import train
from cernet_cli.training.rules import bptt
from cernet_cli.training.schedules import alpha_scale_at, lr_at


def test_lr_values_at_given_epochs():
    assert [lr_at(e, 10, 0.1) for e in (0, 5, 9)] == [0.1, 0.1, 0.1]
    # cosine, warm-up 2 of 10 epochs: 0.05, 0.1, then 0.1 * 0.5 (1 + cos(pi (e - 2) / 8))
    assert lr_at(0, 10, 0.1, "cosine", 2) == pytest.approx(0.05)
    assert lr_at(1, 10, 0.1, "cosine", 2) == pytest.approx(0.1)
    assert lr_at(2, 10, 0.1, "cosine", 2) == pytest.approx(0.1)
    assert lr_at(6, 10, 0.1, "cosine", 2) == pytest.approx(0.05)  # half-way down the cosine
    assert lr_at(9, 10, 0.1, "cosine", 2) == pytest.approx(0.1 * 0.5 * (1 + math.cos(math.pi * 7 / 8)))
    assert lr_at(0, 100, 0.1, "cosine") == pytest.approx(0.1)  # no warm-up: starts at base
    # onecycle, warm-up 4 of 10: 0.004 rising linearly to 0.1 at epoch 4, then cosine to 1e-5 at the last
    assert lr_at(0, 10, 0.1, "onecycle", 4) == pytest.approx(0.004)
    assert lr_at(2, 10, 0.1, "onecycle", 4) == pytest.approx(0.052)
    assert lr_at(4, 10, 0.1, "onecycle", 4) == pytest.approx(0.1)
    assert lr_at(9, 10, 0.1, "onecycle", 4) == pytest.approx(1e-5)
    assert lr_at(30, 100, 0.1, "onecycle") == pytest.approx(0.1)  # default rise: 30% of the epochs
    with pytest.raises(ValueError, match="schedule"):
        lr_at(0, 10, 0.1, "linear")


def test_hold_keeps_the_rate_then_falls_along_a_cosine():
    # hold 0.5 of 10 epochs: 0.1 for epochs 0-4, then 0.1 * 0.5 (1 + cos(pi (e - 5) / 5))
    assert [lr_at(e, 10, 0.1, "hold", hold=0.5) for e in range(5)] == [0.1] * 5
    for e in range(5, 10):
        assert lr_at(e, 10, 0.1, "hold", hold=0.5) == pytest.approx(0.1 * 0.5 * (1 + math.cos(math.pi * (e - 5) / 5)))
    assert lr_at(9, 10, 0.1, "hold", hold=0.5) > 0  # the last epoch still learns
    assert lr_at(7, 10, 0.1, "hold", hold=0.8) == 0.1  # held longer
    assert lr_at(0, 10, 0.1, "hold", hold=0) == pytest.approx(lr_at(0, 10, 0.1, "cosine"))  # no hold: a cosine


def test_alpha_scale_values_at_given_epochs():
    assert alpha_scale_at(500, 1000) == 1.0 and alpha_scale_at(500, 1000, None) == 1.0
    # the released code: 1 at epoch 0, 0.5 at 4,000, 0 from 8,000 of 10,000 on
    assert [alpha_scale_at(e, 10_000, 0.8) for e in (0, 4000, 8000, 9999)] == [1.0, 0.5, 0.0, 0.0]
    with pytest.raises(ValueError):
        alpha_scale_at(0, 10, 1.5)


def _record(monkeypatch):
    """Record, every epoch, the lr the optimizer steps with and the alpha the loss sees."""
    seen = {"lr": [], "alpha": [], "done": []}

    class RecordingAdam(torch.optim.Adam):
        def step(self, *a, **kw):
            seen["lr"].append([g["lr"] for g in self.param_groups])
            return super().step(*a, **kw)

    real_epoch = bptt.bptt_epoch

    def epoch(net, *a, **kw):
        seen["alpha"].append(net.alpha.detach().clone().numpy())
        return real_epoch(net, *a, **kw)

    monkeypatch.setattr(torch.optim, "Adam", RecordingAdam)
    monkeypatch.setattr(bptt, "bptt_epoch", epoch)
    return seen, lambda done, loss, best: seen["done"].append(done)


def test_train_applies_the_lr_schedule_every_epoch(monkeypatch, tmp_path):
    seen, progress = _record(monkeypatch)
    train(
        TrainConfig(preset="D", epochs=10, rule=BPTTConfig(lr=0.1, schedule="onecycle", warmup=4)),
        toy_dataset(T=20),
        progress=progress,
        out=tmp_path,
    )
    assert seen["done"] == list(range(1, 11))
    lrs = [g[0] for g in seen["lr"]]
    assert all(len(set(g)) == 1 for g in seen["lr"])  # every parameter group
    assert lrs[0] == pytest.approx(0.004) and lrs[4] == pytest.approx(0.1) and lrs[9] == pytest.approx(1e-5)
    assert lrs == pytest.approx([lr_at(e, 10, 0.1, "onecycle", 4) for e in range(10)])
    meta = json.loads((tmp_path / "seed_00.json").read_text())
    assert meta["training"]["schedule"] == "onecycle" and meta["training"]["warmup"] == 4


def test_train_decays_alpha_and_restores_it_in_the_checkpoint(monkeypatch, tmp_path):
    seen, progress = _record(monkeypatch)
    res = train(
        TrainConfig(preset="E", epochs=10, rule=BPTTConfig(lr=1e-2, alpha_decay_at=0.5)),
        toy_dataset(T=20),
        progress=progress,
        out=tmp_path,
    )
    alpha0 = np.array(res.config.alpha, dtype=np.float32)
    a = np.stack(seen["alpha"])
    np.testing.assert_allclose(a[0], alpha0, rtol=1e-6)
    np.testing.assert_allclose(a[2], 0.6 * alpha0, rtol=1e-6)  # 1 - 2 / (0.5 * 10)
    assert (a[5:] == 0).all()  # 0 from half the epochs on
    assert [g[0] for g in seen["lr"]] == [1e-2] * 10  # the lr untouched
    from cernet_cli.model.memory import load_model

    np.testing.assert_allclose(load_model(tmp_path).net.alpha.numpy(), alpha0)  # the model keeps its alpha


def test_hold_holds_the_rate_until_the_feedback_is_zero(monkeypatch, tmp_path):
    seen, progress = _record(monkeypatch)
    train(
        TrainConfig(preset="E", epochs=10, rule=BPTTConfig(lr=1e-2, schedule="hold", alpha_decay_at=0.6)),
        toy_dataset(T=20),
        progress=progress,
        out=tmp_path,
    )
    lrs, a = [g[0] for g in seen["lr"]], np.stack(seen["alpha"])
    assert lrs[:7] == [1e-2] * 7 and (a[5] > 0).all() and (a[6:] == 0).all()  # the open-loop epochs start at 6
    assert lrs == pytest.approx([lr_at(e, 10, 1e-2, "hold", hold=0.6) for e in range(10)])
    assert all(x > y for x, y in zip(lrs[6:], lrs[7:]))  # ... then falls over the open-loop epochs
    meta = json.loads((tmp_path / "seed_00.json").read_text())
    assert meta["training"]["schedule"] == "hold"


def test_defaults_leave_training_unchanged(monkeypatch):
    ds = toy_dataset(T=20)
    default = train(TrainConfig(preset="E", epochs=8, rule=BPTTConfig(lr=1e-2)), ds).history

    class NoSchedule(schedules.EpochSchedule):  # training as before the hook
        def __call__(self, epoch):
            pass

    monkeypatch.setattr(schedules, "EpochSchedule", NoSchedule)
    before = train(TrainConfig(preset="E", epochs=8, rule=BPTTConfig(lr=1e-2)), ds).history
    np.testing.assert_array_equal(default, before)
    monkeypatch.undo()
    cosine = train(TrainConfig(preset="E", epochs=8, rule=BPTTConfig(lr=1e-2, schedule="cosine")), ds).history
    assert not np.array_equal(cosine[2:], default[2:])  # ... and a schedule does change it


def test_cli_options_reach_the_checkpoint(tmp_path):
    from cernet_cli.cli import app

    ds = toy_dataset(T=20)
    from cernet_cli.data.dataset import save_dataset

    save_dataset(ds, tmp_path / "toy.npz")
    r = CliRunner().invoke(
        app,
        [
            "train",
            "--data",
            str(tmp_path / "toy.npz"),
            "--preset",
            "A",
            "--epochs",
            "4",
            "--schedule",
            "cosine",
            "--warmup",
            "2",
            "--alpha-decay-at",
            "0.5",
            "--threads",
            "1",
            "--out",
            str(tmp_path / "run"),
        ],
    )
    assert r.exit_code == 0, r.output
    meta = json.loads((tmp_path / "run" / "seed_00.json").read_text())
    assert meta["training"]["schedule"] == "cosine" and meta["training"]["warmup"] == 2
    assert meta["training"]["alpha_decay"] == 0.5


def _dtw(a, b):
    """Plain DTW (squared steps, square root at the end): dtaidistance's ``dtw.distance``."""
    D = np.full((len(a) + 1, len(b) + 1), np.inf)
    D[0, 0] = 0.0
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            D[i, j] = (a[i - 1] - b[j - 1]) ** 2 + min(D[i - 1, j], D[i, j - 1], D[i - 1, j - 1])
    return np.sqrt(D[-1, -1])


def _one_nn(generated, reference, labels):
    return [labels[int(np.argmin([np.mean([_dtw(g[:, d], r[:, d]) for d in range(3)]) for r in reference]))] for g in generated]


def test_nearest_letters_is_the_per_axis_dtw_1nn():
    from cernet_cli.metrics.dtw import nearest_letters

    ref = toy_dataset(K=3, T=15)
    rng = np.random.default_rng(0)
    gen = ref.trajectories[[2, 0, 1, 1]] + rng.normal(0, 0.004, (4, 15, 3))
    gen[3] = 0.5 * (ref.trajectories[0] + ref.trajectories[1]) + 0.6 * (ref.trajectories[0] - ref.trajectories[1])
    named, D = nearest_letters(gen, ref.trajectories, ref.labels)
    assert named == _one_nn(gen, ref.trajectories, ref.labels)
    assert named[:3] == ["c", "a", "b"] and named[3] == "a"  # the last one is nearer a than b
    assert D.shape == (4, 3)
    assert D[0, 1] == pytest.approx(np.mean([_dtw(gen[0][:, d], ref.trajectories[1][:, d]) for d in range(3)]))


def test_demo_reports_how_many_generated_letters_read(tmp_path):
    from dataclasses import replace

    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.experiments.demo import DemoConfig, demo_training, run_demo

    training = replace(demo_training(), epochs=30)
    s = run_demo(
        DemoConfig(out=tmp_path, train=training, letters="bek", trials=1, rerun="off", perturb_letters="b"), log=lambda *_: None
    )
    g = load_dataset(tmp_path / "generated.npz")
    train_ds = load_dataset("builtin").select(list("bek"))
    expected = _one_nn(g.trajectories, train_ds.trajectories, train_ds.labels)
    assert s["generate"]["recognised_as"] == dict(zip("bek", expected))
    ok = sum(a == b for a, b in zip("bek", expected))
    assert s["generate"]["read_correctly"] == ok
    assert f"{ok}/3 read correctly" in (tmp_path / "report.md").read_text()
