"""Defaults chosen from the data (training/recipe.py): the rule, and `cernet train` / train() applying
it only to the options not given."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from helpers import toy_dataset
from test_cli_messages import _train_args

from cernet_cli.data.alphabet import builtin_alphabet
from cernet_cli.data.dataset import Dataset, save_dataset
from cernet_cli.training.config import BPTTConfig, TrainConfig, from_options, resolve
from cernet_cli.training.loop import train
from cernet_cli.training.recipe import BATCH, MAX_EPOCHS, MIN_BATCH_EPOCHS, auto_recipe, data_size


def takes(k: int, classes: int = 3, T: int = 30) -> Dataset:
    one = np.concatenate([toy_dataset(3, T).trajectories * (1 + 0.1 * j) for j in range(-(-classes // 3))])[:classes]
    x = np.concatenate([one * (1 + 0.03 * i) for i in range(k)])
    labels = [chr(ord("a") + c) for c in range(classes)]
    return Dataset(x, labels * k, 0.05, {"source": "toy"})


def test_one_take_per_class_gets_the_demos_recipe():
    r = auto_recipe(builtin_alphabet())
    assert r == {"preset": "C", "activation": "tanh", "lr": 1.5e-2, "schedule": "constant", "epochs": 2000}


def test_several_takes_learn_a_vector_per_take_a_prefix_loss_and_mini_batches_when_large():
    three, five = auto_recipe(takes(3, 26, 100)), auto_recipe(takes(5, 26, 100))
    for r in (three, five):
        assert r["take_codes"] and r["prefix_loss"] and "preset" not in r
        # one layer of 100 units with C's time constant and rate: ~2.2x cheaper an epoch than C's 300
        assert (r["nodes"], r["tau"], r["alpha"]) == ([100], [10.0], [1e-2])
    # PbDlib 3-shot's size: full batch, 12,000 epochs, the rate held until the feedback is 0, half the loss on prefixes
    assert (three["schedule"], three["epochs"], three.get("batch"), three["prefix_share"]) == ("hold", 12000, None, 0.5)
    # full batches: the feedback falls to 0 at half the epochs, at the rate of one take a class
    assert (three["alpha_decay_at"], three["lr"]) == (0.5, 1.5e-2)
    # 5-shot's: a full batch would leave 7,200 steps, so mini-batches of 39, fewer (costlier) epochs, half on
    # prefixes too, at a higher rate with the feedback at 0 from a quarter of the epochs
    assert (five["schedule"], five["epochs"], five["batch"], five["prefix_share"]) == ("hold", 5500, BATCH, 0.5)
    assert (BATCH, five["lr"], five["alpha_decay_at"]) == (39, 2e-2, 0.25)
    ten = auto_recipe(takes(10, 26, 100))  # twice the takes: half the epochs
    assert (ten["schedule"], ten["batch"], ten["epochs"], ten["prefix_share"], ten["lr"]) == ("hold", BATCH, 2800, 0.5, 2e-2)
    assert auto_recipe(takes(4, 26, 100))["epochs"] == 9000 and "batch" not in auto_recipe(takes(4, 26, 100))
    assert auto_recipe(takes(3, 400, 200))["epochs"] == MIN_BATCH_EPOCHS  # a large set: the fewest
    assert auto_recipe(takes(2, 2, 10))["epochs"] == MAX_EPOCHS  # a tiny set: the most epochs
    assert data_size(takes(3)) == {"classes": 3, "takes": 9, "max_takes": 3, "steps": 30, "dims": 3}


def test_the_recipes_network_gives_way_to_the_users_whole():
    """A preset or layer sizes given replace the recipe's 100 units whole (its tau and alpha too);
    a time constant given alone keeps the recipe's layer."""
    from cernet_cli.training.config import TrainConfig, resolve

    ds = takes(3)
    bare = resolve(TrainConfig(), ds)
    assert (bare.preset, bare.nodes, bare.tau, bare.alpha) == (None, [100], [10.0], [1e-2])
    assert bare.model_config(3).nodes == [100]
    f = resolve(TrainConfig(preset="F"), ds)
    assert (f.preset, f.nodes, f.tau, f.alpha) == ("F", None, None, None) and f.model_config(3).nodes == [250, 70, 20]
    three = resolve(TrainConfig(nodes=[120, 40, 20]), ds)
    assert three.model_config(3).tau == [10.0, 20.0, 40.0]  # the fallback preset's, not the recipe's one layer
    slow = resolve(TrainConfig(tau=[20.0]), ds)
    assert (slow.nodes, slow.tau, slow.alpha) == ([100], [20.0], [1e-2])
    one = resolve(TrainConfig(), builtin_alphabet())  # one take a class: C, as before
    assert (one.preset, one.nodes) == ("C", None)


def test_bare_cli_takes_the_recipe_and_each_option_given_overrides_its_part(monkeypatch, tmp_path):
    data = str(save_dataset(takes(3), tmp_path / "three.npz"))
    out = ["--out", str(tmp_path / "r"), "--data", data]
    bare = _train_args(monkeypatch, out)
    want = auto_recipe(takes(3))
    assert (bare["nodes"], bare["lr"], bare["alpha_decay_at"], bare["take_codes"], bare["prefix_loss"]) == (
        [100],
        1.5e-2,
        0.5,
        True,
        True,
    )
    mine = _train_args(monkeypatch, [*out, "--lr", "1e-3", "--no-take-codes", "--preset", "B"])
    assert (mine["preset"], mine["lr"], mine["alpha_decay_at"], mine["take_codes"]) == ("B", 1e-3, 0.5, False)
    explicit = _train_args(monkeypatch, [*out, "--epochs", "50"])  # an explicit length: as before the recipe
    assert (explicit["epochs"], explicit["lr"], explicit["alpha_decay_at"], explicit["take_codes"]) == (50, 3e-3, None, False)
    assert (explicit["prefix_loss"], explicit["batch"]) == (False, None)
    assert want["epochs"] == _train_args(monkeypatch, out)["epochs"]
    ref = _train_args(monkeypatch, [*out, "--rule", "release"])  # the released regime: its own protocol
    assert ref["preset"] == "E" and not ref.get("take_codes")


def test_epochs_scale_trains_the_recipe_longer_with_its_own_schedule(tmp_path):
    """--epochs-scale K: the epochs chosen from the data times K and every other part of the
    recipe as it is (an explicit --epochs drops the recipe's rate and schedules; this does not);
    refused beside --epochs; a real run trains that many epochs and says so in run.json."""
    import json

    from typer.testing import CliRunner

    from cernet_cli.cli import app
    from cernet_cli.training.config import ConfigError, from_options, resolve

    three = takes(3, 26, 100)  # PbDlib 3-shot's size: 12,000 full-batch epochs
    base = resolve(from_options("bptt", data=three), three)
    twice = resolve(from_options("bptt", data=three, epochs_scale=2), three)
    assert (base.epochs, twice.epochs) == (12000, 24000) and twice.rule == base.rule
    assert twice.to_dict() == {**base.to_dict(), "epochs": 24000}  # the epochs that train, as every recipe value
    assert resolve(twice, three).to_dict() == twice.to_dict()  # resolving again changes nothing
    five = takes(5, 26, 100)  # mini-batches: their epochs scale the same way
    assert resolve(from_options("bptt", data=five, epochs_scale=1.5), five).epochs == int(1.5 * auto_recipe(five)["epochs"])
    with pytest.raises(ConfigError, match="--epochs-scale scales the epochs chosen"):
        resolve(from_options("bptt", data=three, epochs=100, epochs_scale=2), three)
    with pytest.raises(ConfigError, match="epochs_scale must be"):
        resolve(from_options("bptt", data=three, epochs_scale=0), three)
    # the CLI: a one-take set (2,000 epochs) at 1/100: 20 epochs, recorded; a bad scale is one line, exit 2
    data = str(save_dataset(takes(1), tmp_path / "one.npz"))
    r = CliRunner().invoke(app, ["train", "--data", data, "--out", str(tmp_path / "r"), "--epochs-scale", "0.01"])
    assert r.exit_code == 0, r.output
    run = json.loads((tmp_path / "r" / "run.json").read_text())
    assert (run["epochs"], run["config"]["epochs"]) == (20, 20)
    assert run["config"]["rule"]["lr"] == 1.5e-2  # the recipe's rate, not the explicit-epochs 3e-3
    bad = CliRunner().invoke(app, ["train", "--data", data, "--out", str(tmp_path / "b"), "--epochs-scale", "-1"])
    assert bad.exit_code == 2 and "epochs_scale must be" in bad.output and "Traceback" not in bad.output
    # a run stopped part-way goes on with the same command and --resume (its saved epochs are the scaled ones)
    from test_resume import Killed, stop_at

    from cernet_cli.cli.train import config_for
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.training.config import from_options
    from cernet_cli.training.loop import train

    cfg = config_for(load_dataset(data), data=data, epochs_scale=0.01, save_every=5)
    with pytest.raises(Killed):
        train(cfg, out=tmp_path / "k", progress=stop_at(12, Killed()))
    go = ["train", "--data", data, "--out", str(tmp_path / "k"), "--epochs-scale", "0.01", "--save-every", "5", "--resume"]
    r = CliRunner().invoke(app, go)
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "k" / "run.json").read_text())["resumed_from"] == 10


def test_a_run_with_take_codes_ends_with_the_takes_command_and_the_longer_hint(tmp_path):
    """A model that learnt a vector per take: `cernet train` ends with `cernet generate --takes`
    among the next commands, and, while its fidelity is over 0.5, with the --epochs-scale hint; a
    one-take run with neither."""
    from typer.testing import CliRunner

    from cernet_cli.cli import app

    two = str(save_dataset(takes(2), tmp_path / "two.npz"))
    r = CliRunner().invoke(
        app, ["train", "--data", two, "--out", str(tmp_path / "r"), "--epochs-scale", "0.002"], env={"COLUMNS": "200"}
    )
    assert r.exit_code == 0, r.output
    assert "--takes --out" in r.output and "--epochs-scale K" in r.output  # 8 epochs: far from faithful
    assert "2 takes of a letter at the fewest: more takes recognise" in " ".join(r.output.split())
    one = str(save_dataset(takes(1), tmp_path / "one.npz"))
    r = CliRunner().invoke(
        app, ["train", "--data", one, "--out", str(tmp_path / "o"), "--epochs-scale", "0.005"], env={"COLUMNS": "200"}
    )
    assert r.exit_code == 0, r.output
    assert "next:" in r.output and "--takes" not in r.output and "--epochs-scale K" not in r.output
    assert "1 take of a letter at the fewest" in " ".join(r.output.split())
    five = str(save_dataset(takes(5), tmp_path / "five.npz"))
    r = CliRunner().invoke(
        app, ["train", "--data", five, "--out", str(tmp_path / "f"), "--epochs-scale", "0.002"], env={"COLUMNS": "200"}
    )
    assert r.exit_code == 0, r.output
    assert "next:" in r.output and "at the fewest" not in r.output


def test_help_states_the_rule():
    from typer.testing import CliRunner

    from cernet_cli.cli import app

    h = CliRunner().invoke(app, ["train", "--help"], env={"COLUMNS": "200"}).output
    assert "chooses its recipe from the data" in h and "--take-codes" in h and "--prefix-loss" in h and "--batch 39" in h
    assert "--prefix-share 0.5" in h and "--no-recover" in h and "--epochs-scale K" in h


def test_api_fills_only_the_options_left_auto(tmp_path):
    ds = takes(3)
    train(TrainConfig(epochs=2, threads=1), ds, out=tmp_path / "a")
    c = json.loads((tmp_path / "a" / "run.json").read_text())["config"]
    assert (c["preset"], c["nodes"], c["rule"]["lr"], c["rule"]["take_codes"]) == (None, [100], 3e-3, False)
    c = resolve(TrainConfig(), ds)
    assert (c.preset, c.nodes, c.rule.lr, c.rule.take_codes) == (None, [100], 1.5e-2, True)
    c = resolve(TrainConfig(epochs=7, rule=BPTTConfig(lr=1e-3)), ds)
    assert (c.epochs, c.rule.lr, c.rule.take_codes) == (7, 1e-3, False)


@pytest.mark.parametrize("k", [1, 3])
def test_take_codes_train_and_keep_each_class_centred(k, tmp_path):
    from cernet_cli.training.config import from_options, resolve
    from cernet_cli.training.parts import RunData
    from cernet_cli.training.rules.bptt import BPTTRule

    ds = takes(k)
    config = resolve(from_options("bptt", data=ds, preset="A", epochs=5, lr=1e-2, take_codes=True, threads=1, device="cpu"), ds)
    r = BPTTRule(config, RunData.load(config, ds), None)
    for e in range(5):
        r.epoch(e)
    d = r.codes.d[0].numpy()
    for c in range(3):
        assert np.allclose(d[np.array(ds.class_index) == c].mean(0), 0, atol=1e-6)
    assert (np.abs(d).max() > 1e-3) == (k > 1)  # a take alone in its class keeps its one-hot


@pytest.mark.parametrize("batch", [None, 4])
def test_a_run_with_take_codes_resumes_exactly(batch, tmp_path):
    """The per-take vectors and their Adam moments are part of the resume state (mini-batches:
    the resumed epochs draw the same order)."""
    from test_resume import Killed, _same_run, stop_at

    from cernet_cli.training.config import from_options
    from cernet_cli.training.loop import train

    data = str(save_dataset(takes(2), tmp_path / "two.npz"))
    kw = dict(preset="A", lr=1e-2, take_codes=True, seeds=1, epochs=8, save_every=4, threads=1, batch=batch)
    a, b = tmp_path / "straight", tmp_path / "killed"
    ra = train(from_options(**kw), data, out=a)
    with pytest.raises(Killed):
        train(from_options(**kw), data, out=b, progress=stop_at(6, Killed()))
    rb = train(from_options(**kw), data, out=b, resume=True)
    assert rb.resumed_from == 4
    _same_run(a, b, ra, rb)


@pytest.mark.parametrize("batch", [None, 4])
def test_the_take_codes_of_the_best_epoch_are_stored_and_become_the_recognisers_hypotheses(batch, tmp_path):
    """The checkpoint keeps the class vector learnt for each take at the epoch whose weights it
    holds; recognition uses them as its per-take hypotheses instead of fitting new ones (full
    batch: the loss of the stored weights with them is the best loss; mini-batches: the best
    epoch's loss is its batches' mean, taken as they stepped, so only close to it; that the stored
    weights and vectors are the ones the best epoch started from is the next test's)."""
    from safetensors.torch import load_file

    from cernet_cli import load_model
    from cernet_cli.inference.calibration import find_calibration
    from cernet_cli.inference.config import InferConfig
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    ds = takes(2)
    data = save_dataset(ds, tmp_path / "two.npz")
    r = train(
        TrainConfig(preset="A", seeds=1, epochs=12, threads=1, rule=BPTTConfig(lr=1e-2, take_codes=True, batch=batch)),
        str(data),
        out=tmp_path / "r",
    )
    mem = load_model(tmp_path / "r")
    codes = mem.take_codes(ds.labels)
    assert codes.shape == (len(ds.labels), len(ds.classes))
    onehot = np.eye(len(ds.classes))[np.array(ds.class_index)]
    assert np.abs(codes - onehot).max() > 1e-3  # learnt, not the one-hot
    assert mem.take_codes(list(reversed(ds.labels))) is None  # other takes: not these vectors
    # the stored vectors are the best epoch's: the loss of the stored weights with them is the best loss
    from cernet_cli.model.bptt import Want, loss_and_grads

    y = torch.as_tensor(mem.to_norm(np.asarray(ds.trajectories, dtype=np.float64)), dtype=mem.net.W_o.dtype)
    C = torch.as_tensor(codes, dtype=mem.net.W_o.dtype).unsqueeze(0)
    loss = float(loss_and_grads(mem.net, C, y.unsqueeze(0), Want(want_params=False))[0][0])
    assert loss == pytest.approx(r.min_loss[0], rel=1e-6 if batch is None else 0.1)
    assert "take_codes" in load_file(str(tmp_path / "r" / "seed_00.safetensors"))
    cal, why = find_calibration(mem, InferConfig(), save=False)
    assert why is None and np.allclose(cal.demo_C, codes)
    assert cal.fitted_with["demo_C_iters"] == "learnt in training (take codes)"


def test_mini_batches_visit_every_take_once_per_epoch_one_adam_step_each(monkeypatch):
    """``batch`` b: ceil(N / b) gradient steps an epoch, each on b takes (the last on the rest),
    every take exactly once, in an order that changes from epoch to epoch; the take codes of a
    batch's takes only move in its step."""
    from cernet_cli.model import bptt
    from cernet_cli.training.config import from_options, resolve
    from cernet_cli.training.parts import RunData
    from cernet_cli.training.rules import bptt as rules_bptt

    ds = takes(3)  # 9 takes
    config = resolve(
        from_options(
            "bptt", data=ds, preset="A", epochs=3, lr=1e-2, take_codes=True, batch=4, threads=1, device="cpu", kernel="torch"
        ),
        ds,
    )
    r = rules_bptt.BPTTRule(config, RunData.load(config, ds), None)
    x = r.x[0].numpy()
    seen, real = [], bptt.loss_and_grads

    def spy(net, C, y, *a, **kw):
        assert kw["want"].want_params  # no pass over the whole set of its own: steps only
        before = r.codes.m.clone()
        seen.append(([int(np.flatnonzero((x == t).all(axis=(1, 2)))[0]) for t in y[0].numpy()], before))
        return real(net, C, y, *a, **kw)

    monkeypatch.setattr(rules_bptt, "loss_and_grads", spy)
    steps = []
    for e in range(3):
        n0 = len(seen)
        r.epoch(e)
        steps.append([rows for rows, _ in seen[n0:]])
    for epoch in steps:
        assert [len(rows) for rows in epoch] == [4, 4, 1]
        assert sorted(sum(epoch, [])) == list(range(9))
    assert steps[0] != steps[1]  # a fresh order each epoch
    # the step of batch 0 moved the Adam moments of its own takes only
    (rows0, m0), (_, m1) = seen[0], seen[1]
    changed = np.flatnonzero((m1 - m0).abs().amax(dim=(0, 2)).numpy() > 0)
    assert sorted(changed) == sorted(rows0)


def test_with_mini_batches_best_so_far_keeps_what_its_best_epoch_started_from_and_scores_its_batches(monkeypatch):
    """An epoch of mini-batches has no pass over the whole set: its loss is the mean of its
    batches' losses (weighted by their takes), and a new best keeps the weights, take codes and
    Adam moments the epoch started from (the weights its first batch's loss is exactly that of)."""
    from cernet_cli.model import bptt
    from cernet_cli.training.config import from_options, resolve
    from cernet_cli.training.parts import RunData
    from cernet_cli.training.rules import bptt as rules_bptt

    ds = takes(3)  # 9 takes: batches of 4, 4, 1
    config = resolve(
        from_options(
            "bptt",
            data=ds,
            preset="A",
            seeds=2,
            epochs=6,
            lr=1e-2,
            take_codes=True,
            batch=4,
            threads=1,
            device="cpu",
            kernel="torch",
        ),
        ds,
    )
    r = rules_bptt.BPTTRule(config, RunData.load(config, ds), None)
    losses, real = [], bptt.loss_and_grads

    def spy(net, C, y, *a, **kw):
        out = real(net, C, y, *a, **kw)
        losses.append((out[0].double(), y.shape[1]))
        return out

    monkeypatch.setattr(rules_bptt, "loss_and_grads", spy)
    started = []
    for e in range(6):
        started.append(
            ([t.detach().clone() for t in r.tracked], [r.opt.state[p]["exp_avg"].clone() for p in r.params] if e else None)
        )
        n0 = len(losses)
        loss, _ = r.epoch(e)
        mean = sum(l * n for l, n in losses[n0:]) / 9
        assert np.allclose(loss, mean.numpy(), rtol=1e-12) and np.allclose(r.best.history[e], loss, rtol=1e-6)
    for i in range(2):  # each seed: its best epoch's starting weights and take codes, bit for bit
        e = int(r.best.epoch[i])
        assert e > 0 and r.best.loss[i] == pytest.approx(float(r.best.history[e, i]), rel=1e-6)
        for kept, then in zip(r.best.weights, started[e][0]):
            assert torch.equal(kept[i], then[i])
        for kept, then in zip(r.recovery.m, started[e][1]):  # and the Adam moments it went on from
            assert torch.equal(kept[i], then[i])
    assert not torch.equal(r.best.weights[0], r.params[0].detach())  # not the weights after its steps


def test_a_checkpoint_whose_take_codes_do_not_match_its_labels_is_refused(tmp_path):
    import json

    from cernet_cli import load_model
    from cernet_cli.model.checkpoint import CheckpointError
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    ds = takes(2)
    train(
        TrainConfig(preset="A", seeds=1, epochs=3, threads=1, rule=BPTTConfig(take_codes=True)),
        save_dataset(ds, tmp_path / "two.npz"),
        out=tmp_path / "r",
    )
    j = tmp_path / "r" / "seed_00.json"
    meta = json.loads(j.read_text())
    meta["take_code_labels"] = meta["take_code_labels"][:-1]
    j.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="weights do not match"):
        load_model(tmp_path / "r")


def test_prefix_weights_are_the_mean_over_prefix_lengths_of_each_prefixs_mean_loss():
    from cernet_cli.training.rules.bptt import prefix_weights

    T, B = 12, 3
    terms = torch.rand(B, T, dtype=torch.float64)
    by_prefix = torch.stack([terms[:, :n].mean() for n in range(1, T + 1)]).mean()
    w = prefix_weights(T, B).double()
    assert float((terms * w).sum()) == pytest.approx(float(by_prefix), rel=1e-6)
    assert float(w.sum()) == pytest.approx(1 / B) and bool((w[:-1] > w[1:]).all())  # the first steps count most
    # prefix_share 0.5: half that, half Eq. 7's mean over steps and takes
    half = prefix_weights(T, B, 0.5).double()
    assert float((terms * half).sum()) == pytest.approx(0.5 * float(by_prefix) + 0.5 * float(terms.mean()), rel=1e-6)
    assert torch.equal(prefix_weights(T, B, 1.0), prefix_weights(T, B))


@pytest.mark.parametrize("batch", [None, 4])
def test_prefix_loss_trains_on_the_weighted_loss_and_keeps_its_best(batch, tmp_path):
    """With prefix_loss the run's loss is the prefix-weighted one (with mini-batches too), and the
    stored weights and take codes give exactly the best of it (mini-batches: close to it, nearer
    than the unweighted loss of the same weights; the best epoch's loss is its batches' mean)."""
    from cernet_cli import load_model
    from cernet_cli.model.bptt import Want, loss_and_grads
    from cernet_cli.training.config import from_options
    from cernet_cli.training.rules.bptt import prefix_weights

    ds = takes(2)
    data = save_dataset(ds, tmp_path / "two.npz")
    kw = dict(preset="A", lr=1e-2, take_codes=True, seeds=1, epochs=10, threads=1, batch=batch)
    r = train(from_options(prefix_loss=True, **kw), str(data), out=tmp_path / "r")
    plain = train(from_options(**kw), str(data))
    assert not np.allclose(r.history, plain.history)  # a different objective
    mem = load_model(tmp_path / "r")
    y = torch.as_tensor(mem.to_norm(np.asarray(ds.trajectories, dtype=np.float64)), dtype=mem.net.W_o.dtype).unsqueeze(0)
    C = torch.as_tensor(mem.take_codes(ds.labels), dtype=mem.net.W_o.dtype).unsqueeze(0)
    w = prefix_weights(y.shape[2], y.shape[1])
    loss = float(loss_and_grads(mem.net, C, y, Want(want_params=False), weight=w)[0][0])
    assert loss == pytest.approx(r.min_loss[0], rel=1e-5 if batch is None else 0.1)
    if batch is not None:
        unweighted = float(loss_and_grads(mem.net, C, y, Want(want_params=False))[0][0])
        assert abs(loss - r.min_loss[0]) < abs(unweighted - r.min_loss[0]) / 5


def test_a_stop_inside_a_mini_batch_epoch_waits_for_its_end_and_resumes_exactly(monkeypatch, tmp_path):
    """SIGTERM between two mini-batch steps: the epoch finishes (resume counts whole epochs), the
    run stops after it with its state saved, and --resume then equals a straight run."""
    import os
    import signal

    from test_resume import _same_run

    from cernet_cli.signals import handle_stops
    from cernet_cli.training.rules import bptt as rules_bptt

    data = str(save_dataset(takes(2), tmp_path / "two.npz"))  # 6 takes: 2 batches of 4 an epoch
    kw = dict(preset="A", lr=1e-2, take_codes=True, seeds=1, epochs=8, save_every=100, threads=1, batch=4, kernel="torch")
    a, b = tmp_path / "straight", tmp_path / "stopped"
    ra = train(from_options(**kw), data, out=a)
    steps, real = [], rules_bptt.loss_and_grads

    def spy(*args, **k):
        if k["want"].want_params:
            steps.append(1)
            if len(steps) == 7:  # epoch 3's first batch: its second still to come
                os.kill(os.getpid(), signal.SIGTERM)
        return real(*args, **k)

    monkeypatch.setattr(rules_bptt, "loss_and_grads", spy)
    with handle_stops():
        stopped = train(from_options(**kw), data, out=b)
    monkeypatch.undo()
    assert stopped.interrupted and stopped.epochs_done == 4 and len(steps) == 8
    rb = train(from_options(**kw), data, out=b, resume=True)
    assert rb.resumed_from == 4
    _same_run(a, b, ra, rb)
