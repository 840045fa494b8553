"""Going back after a blow-up (training/recovery.py): the seed that blew up returns to its best
epoch's weights, take codes and Adam moments and takes half-size steps; the other seeds are untouched."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import nan_epochs
from test_recipe import takes

from cernet_cli.data.dataset import save_dataset
from cernet_cli.training import recovery as R
from cernet_cli.training.config import from_options, resolve
from cernet_cli.training.loop import train
from cernet_cli.training.parts import RunData
from cernet_cli.training.rules.bptt import BPTTRule


def rule(batch=None, recover=True, take_codes=True) -> BPTTRule:
    ds = takes(2)
    config = resolve(
        from_options(
            "bptt",
            data=ds,
            preset="A",
            seeds=2,
            epochs=200,
            lr=1e-2,
            take_codes=take_codes,
            batch=batch,
            recover=recover,
            threads=1,
            device="cpu",
        ),
        ds,
    )
    return BPTTRule(config, RunData.load(config, ds), None)


def blow_up(r: BPTTRule, member: int) -> None:
    """Weights of ``member`` far from anything trained: its loss jumps by orders of magnitude."""
    with torch.no_grad():
        for p in r.params:
            p[member].add_(torch.randn_like(p[member]), alpha=3.0)


@pytest.mark.parametrize("batch", [None, 2])
def test_a_seed_that_stays_blown_up_goes_back_to_its_best_weights_codes_and_moments(batch):
    r, calm = rule(batch), rule(batch)
    for e in range(20):
        r.epoch(e), calm.epoch(e)
    blow_up(r, 0)
    best_w = [w[0].clone() for w in r.best.weights]
    best_m = [m[0].clone() for m in r.recovery.m]
    best_codes_m = r.recovery.code_m[0].clone()
    went = None
    for e in range(20, 20 + R.PATIENCE + 1):
        r.epoch(e)
        calm.epoch(e)
        if r.recovery.backs[0]:
            went = e
            break
    # the loss stayed over 10x the best, so after PATIENCE epochs seed 0 went back, once
    assert went == 20 + R.PATIENCE - 1 and r.recovery.backs == [[went], []]
    assert list(r.recovery.scale) == [0.5, 1.0]
    # back to the best epoch's weights (full batch: then one step from there, from the best moments
    # with a zero gradient; mini-batches: the epoch's loss is known after its steps, so it went back
    # after them and stands exactly at the best epoch's start, with that epoch's moments)
    for p, w in zip(r.params, best_w):  # a half-size step of lr 1e-2 from it (the blow-up moved them by ~3)
        assert float((p[0] - w).detach().abs().max()) < (0.05 if batch is None else 1e-12)
    st = r.opt.state[r.params[0]]["exp_avg"][0]
    if batch is None:  # the moments it went on from are the best epoch's, decayed by one step
        assert torch.allclose(st, 0.9 * best_m[0], atol=1e-7)
        assert torch.allclose(r.codes.m[0], 0.9 * best_codes_m, atol=1e-7)
    else:
        assert torch.equal(st, best_m[0]) and torch.equal(r.codes.m[0], best_codes_m)
    # the other seed never noticed: it is exactly where a run without the blow-up is
    for p, q in zip(r.params, calm.params):
        assert torch.equal(p[1], q[1])
    assert torch.equal(r.codes.d[1], calm.codes.d[1])
    # and the seed that went back trains on: its loss is back near the best
    for e in range(went + 1, went + 6):
        loss, best = r.epoch(e)
    assert loss[0] < 2 * best[0]


def test_half_size_steps_move_a_seed_half_as_far_as_adam_proposes():
    r = rule(take_codes=False)
    for e in range(3):
        r.epoch(e)
    before = [p.detach().clone() for p in r.params]
    r.recovery.backs = [[2], []]  # seed 0 went back once: half its step
    state = {id(p): {k: v.clone() if torch.is_tensor(v) else v for k, v in r.opt.state[p].items()} for p in r.params}
    r.epoch(3)
    half = [p[0] - b[0] for p, b in zip(r.params, before)]
    # the same step at full size, from the same weights and moments
    with torch.no_grad():
        for p, b in zip(r.params, before):
            p.copy_(b)
        for p in r.params:
            r.opt.state[p].update({k: v.clone() if torch.is_tensor(v) else v for k, v in state[id(p)].items()})
    r.recovery.backs = [[], []]
    r.best.history[3] = 0  # the epoch is taken again
    r.epoch(3)
    full = [p[0] - b[0] for p, b in zip(r.params, before)]
    for h, f in zip(half, full):
        assert torch.allclose(h, 0.5 * f, atol=1e-7)


def test_a_one_epoch_spike_is_left_alone_and_a_non_finite_loss_goes_back_at_once():
    r = rule(take_codes=False)
    for e in range(5):
        r.epoch(e)
    best = r.best.loss.copy()
    spike = np.array([100 * best[0], best[1]])
    assert not r.recovery.check(5, spike, r.best).any() and r.recovery.bad[0] == 1
    assert not r.recovery.check(6, best * 1.5, r.best).any() and r.recovery.bad[0] == 0  # came back down
    back = r.recovery.check(7, np.array([np.nan, best[1]]), r.best)
    assert list(back) == [True, False]


def test_going_back_stops_after_max_backs_and_a_nan_run_then_stops_as_diverged(monkeypatch, tmp_path):
    """A loss that is NaN for good: each epoch sends the seed back, at most MAX_BACKS times; then the
    run stops as diverged with the last finite weights kept (as without recover, MAX_BACKS epochs later)."""
    import cernet_cli.training.rules.bptt as B

    n = nan_epochs(monkeypatch, lambda k: k > 3)
    data = str(save_dataset(takes(1), tmp_path / "one.npz"))
    kw = dict(preset="A", epochs=50, lr=1e-2, threads=1)
    with pytest.raises(B.TrainingDiverged, match=f"epoch {4 + R.MAX_BACKS}"):
        train(from_options(**kw), data, out=tmp_path / "r")
    import json

    meta = json.loads((tmp_path / "r" / "seed_00.json").read_text())
    assert meta["went_back_at"] == [3, 4, 5, 6][: R.MAX_BACKS] and meta["best_epoch"] <= 2
    n["k"] = 0
    with pytest.raises(B.TrainingDiverged, match="epoch 4"):
        train(from_options(recover=False, **kw), data, out=tmp_path / "plain")
    assert "went_back_at" not in json.loads((tmp_path / "plain" / "seed_00.json").read_text())


def test_a_run_that_went_back_resumes_exactly(monkeypatch, tmp_path):
    """The best moments, the step scales and the epochs it went back at are part of the resume state."""
    from test_resume import Killed, _same_run, stop_at

    monkeypatch.setattr(R, "PATIENCE", 2)
    monkeypatch.setattr(R, "BLOWUP", 1.0 + 1e-9)  # any epoch not a new best counts as over the line
    data = str(save_dataset(takes(2), tmp_path / "two.npz"))
    kw = dict(preset="A", lr=5e-2, take_codes=True, seeds=2, epochs=40, save_every=20, threads=1)
    a, b = tmp_path / "straight", tmp_path / "killed"
    ra = train(from_options(**kw), data, out=a)
    import json

    backs = [json.loads((a / f"seed_0{i}.json").read_text())["went_back_at"] for i in range(2)]
    assert any(len(x) > 0 for x in backs)  # the check below covers a run that went back
    with pytest.raises(Killed):
        train(from_options(**kw), data, out=b, progress=stop_at(30, Killed()))
    rb = train(from_options(**kw), data, out=b, resume=True)
    assert rb.resumed_from == 20
    _same_run(a, b, ra, rb)
    assert [json.loads((b / f"seed_0{i}.json").read_text())["went_back_at"] for i in range(2)] == backs


def test_its_resume_state_round_trips():
    r = rule()
    for e in range(4):
        r.epoch(e)
    r.recovery.keep(np.array([True, True]))
    r.recovery.bad[:], r.recovery.backs = [3, 0], [[1, 2], []]
    tensors, meta = r.state(4)
    fresh = rule()
    fresh.restore(tensors, meta, 4)
    a, b = r.recovery, fresh.recovery
    assert (list(b.scale), list(b.bad), b.backs) == ([0.25, 1.0], [3, 0], [[1, 2], []])
    for x, y in zip([*a.m, *a.v, a.code_m, a.code_v], [*b.m, *b.v, b.code_m, b.code_v]):
        assert torch.equal(x, y) and float(x.abs().sum()) > 0


def test_cernet_train_says_which_seed_went_back_and_json_lists_the_epochs(monkeypatch, tmp_path):
    """Two NaN epochs (4 and 5, 0-based 3 and 4) in a run that then trains on: it finishes, says so
    in one line, and --json and the checkpoint list the epochs."""
    import json

    from typer.testing import CliRunner

    from cernet_cli.cli import app

    nan_epochs(monkeypatch, lambda k: k in (4, 5))
    data = str(save_dataset(takes(1), tmp_path / "one.npz"))
    args = ["train", "--data", data, "--preset", "A", "--epochs", "12", "--out", str(tmp_path / "r")]
    r = CliRunner().invoke(app, [*args, "--json", str(tmp_path / "t.json"), "--threads", "1"])
    assert r.exit_code == 0, r.output
    said = " ".join(r.output.split())
    assert "seed 0: the loss blew up and it went back to its best weights 2x (epoch 3, 4)" in said
    assert json.loads((tmp_path / "t.json").read_text())["seeds"][0]["went_back_at"] == [3, 4]
    assert json.loads((tmp_path / "r" / "seed_00.json").read_text())["went_back_at"] == [3, 4]
