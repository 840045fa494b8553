"""The release rule (the released training regime, the facts in cernet_cli/training/rules/release.py) against hand computations."""

import numpy as np
import pytest
import torch

from cernet_cli.model.network import CERNet, ModelConfig
from cernet_cli.training.config import ReleaseConfig
from cernet_cli.training.rules.release import ReleaseRule, clip_deltas, group_lrs, local_pass, release_init
from cernet_cli.training.schedules import alpha_x_at, decay_end_epoch

SLOPE = 0.01


def lrelu(v):
    return np.where(v > 0, v, SLOPE * v)


def dlrelu(v):
    return np.where(v > 0, 1.0, SLOPE)


def small_net(seed=0, nodes=(3, 2), tau=(2.0, 3.0)):
    cfg = ModelConfig(
        list(nodes), list(tau), [1e-2] + [5e-4] * (len(nodes) - 1), n_classes=2, output_dim=2, activation="leaky_relu"
    )
    torch.manual_seed(seed)
    net = CERNet(cfg, 1).double()
    with torch.no_grad():  # weights large enough that the posterior matters
        for p in net.parameters():
            p.copy_(torch.randn_like(p) * 0.8)
    return net


def numpy_reference(W, C, y, tau, ax, ah, clamp, learn_upper):
    """The released rule for a 2-layer network, one sequence at a time, matrix-vector products.

    W: weights of one network (shapes as in the model: W_o (D, H0), W_hh0 (H0, H1), W_c (H1, K)).
    Returns the deltas (summed over sequences and steps) and the released loss.
    """
    Wr0, Wr1, br0, br1 = W["W_r.0"], W["W_r.1"], W["b_r.0"], W["b_r.1"]
    Whh, Wc, Wo, bo = W["W_hh.0"], W["W_c"], W["W_o"], W["b_o"]
    d = {k: np.zeros_like(v) for k, v in W.items()}
    sq, n = 0.0, 0
    for b in range(C.shape[0]):
        hq0, hq1 = np.zeros(len(br0)), np.zeros(len(br1))
        hp1_prev = np.zeros(len(br1))
        for t in range(y.shape[1]):
            hp1 = (1 - 1 / tau[1]) * hq1 + (Wr1 @ lrelu(hq1) + br1 + Wc @ C[b]) / tau[1]
            hp0 = (1 - 1 / tau[0]) * hq0 + (Wr0 @ lrelu(hq0) + br0 + Whh @ lrelu(hp1)) / tau[0]
            x = Wo @ lrelu(hp0) + bo
            eps = x - y[b, t]
            new0 = np.clip(hp0 - ax * dlrelu(hp0) * (Wo.T @ eps), -clamp, clamp)
            e0 = hp0 - new0
            new1 = hp1 - ah * dlrelu(hp1) * (Whh.T @ e0)
            e1 = hp1 - new1
            d["W_o"] += np.outer(eps, lrelu(hp0))
            d["b_o"] += eps
            d["W_c"] += np.outer(e1, C[b])
            d["W_r.0"] += np.outer(e0, lrelu(hq0))
            d["b_r.0"] += e0
            if learn_upper:
                d["W_r.1"] += np.outer(e1, lrelu(hq1))
            d["b_r.1"] += e1
            d["W_hh.0"] += np.outer(e0, lrelu(hp1_prev))
            sq += float(eps @ eps)
            n += 1
            hq0, hq1, hp1_prev = new0, new1, hp1
    return d, sq / n


@pytest.mark.parametrize("learn_upper", [False, True])
def test_deltas_match_a_hand_computation(learn_upper):
    net = small_net()
    W = {k: v.detach()[0].numpy() for k, v in net.named_parameters()}
    rng = np.random.default_rng(1)
    C = np.eye(2)
    y = rng.normal(0, 0.8, (2, 3, 2))
    # alpha_x large and the clamp small enough that both act in these three steps
    ax, ah, clamp = 0.7, 0.05, 0.9
    want, loss = numpy_reference(W, C, y, (2.0, 3.0), ax, ah, clamp, learn_upper)
    out = local_pass(net, torch.as_tensor(C)[None], torch.as_tensor(y)[None], ax, ah, clamp, learn_upper_recurrent=learn_upper)
    assert set(out.deltas) == set(want)
    for k, v in want.items():
        np.testing.assert_allclose(out.deltas[k][0].numpy(), v, rtol=1e-10, atol=1e-12, err_msg=k)
    assert float(out.loss_released[0]) == pytest.approx(loss, rel=1e-12)
    assert np.abs(want["W_hh.0"]).sum() > 0 and np.abs(want["W_c"]).sum() > 0
    if not learn_upper:
        assert not out.deltas["W_r.1"].any()  # the released bug: upper W_r get nothing


def test_clamp_acts_and_can_be_switched_off():
    net = small_net()
    C, y = torch.eye(2, dtype=torch.float64)[None], torch.full((1, 2, 3, 2), 3.0, dtype=torch.float64)
    a = local_pass(net, C, y, 5.0, clamp=0.5)
    b = local_pass(net, C, y, 5.0, clamp=None)
    assert not torch.allclose(a.deltas["W_o"], b.deltas["W_o"])


def test_mean_deltas_divide_by_the_sample_count():
    net = small_net()
    C, y = torch.eye(2, dtype=torch.float64)[None], torch.randn(1, 2, 3, 2, dtype=torch.float64)
    s = local_pass(net, C, y, 0.3)
    m = local_pass(net, C, y, 0.3, mean_deltas=True)
    for k in s.deltas:
        torch.testing.assert_close(m.deltas[k] * 6, s.deltas[k])


def test_alpha_schedule():
    assert alpha_x_at(0, 10_000) == pytest.approx(0.01)
    assert alpha_x_at(4000, 10_000) == pytest.approx(0.005)
    assert alpha_x_at(6000, 10_000) == pytest.approx(0.0025)
    assert alpha_x_at(8000, 10_000) == 0.0
    assert alpha_x_at(9999, 10_000) == 0.0
    # another run length keeps the shape: zero at 80 % of the run
    assert decay_end_epoch(2000) == 1600
    assert alpha_x_at(800, 2000) == pytest.approx(0.005)
    assert alpha_x_at(1600, 2000) == 0.0
    assert alpha_x_at(9999, 10_000, decay=False) == pytest.approx(0.01)


def test_learning_rates_per_group():
    cfg = ModelConfig.from_preset("F")
    lrs = group_lrs(cfg)
    assert lrs["W_o"] == lrs["b_o"] == 0.01 and lrs["W_c"] == 0.005
    assert [lrs[f"W_r.{n}"] for n in range(3)] == [0.005, 0.005, 0.01]
    assert [lrs[f"b_r.{n}"] for n in range(3)] == [0.005, 0.005, 0.01]
    assert [lrs["W_hh.0"], lrs["W_hh.1"]] == [0.005, 0.01]  # the W_hh below each layer
    assert group_lrs(ModelConfig.from_preset("C"))["W_r.0"] == 0.005


@torch.no_grad()
def test_release_init_scale_and_seeding():
    cfg = ModelConfig.from_preset("F")
    net = release_init(cfg, [3, 4])
    assert float(net.W_r[0][0].std()) == pytest.approx(1 / (10 * 250), rel=0.05)
    assert float(net.W_hh[1][0].std()) == pytest.approx(1 / (10 * 70), rel=0.1)  # the lower layer's size
    assert float(net.W_o[0].std()) == pytest.approx(1 / (10 * 250), rel=0.3)
    assert float(net.W_c[0].std()) == pytest.approx(1 / (10 * 26), rel=0.2)
    assert float(net.b_r[0][0].std()) == pytest.approx(0.01, rel=0.2)
    alone = release_init(cfg, [4])
    for p, q in zip(net.parameters(), alone.parameters()):
        torch.testing.assert_close(p[1], q[0])
    assert not torch.equal(net.W_r[0][0], net.W_r[0][1])


def test_one_update_is_clipped_adam():
    net = small_net()
    C, y = torch.eye(2, dtype=torch.float64)[None], torch.randn(1, 2, 3, 2, dtype=torch.float64) * 2
    before = {k: v.detach().clone() for k, v in net.named_parameters()}
    rule = ReleaseRule(net, C, y, epochs=10)
    out = local_pass(net, C, y, rule.alpha_x(0))
    norm = float(torch.sqrt(sum((v**2).sum() for v in out.deltas.values())))
    assert norm > 1.0  # so the clipping acts
    rule.epoch(0)
    lrs = group_lrs(net.cfg)
    for k, p in net.named_parameters():
        g = out.deltas[k].numpy() / (norm + 1e-6)  # clipped to norm 1
        # Adam's first step: m_hat = g, v_hat = g^2
        want = before[k].numpy() - lrs[k] * g / (np.abs(g) + 1e-6)
        np.testing.assert_allclose(p.detach().numpy(), want, rtol=1e-9, atol=1e-12, err_msg=k)


def test_clip_is_per_network():
    d = {"a": torch.tensor([[3.0, 4.0], [0.3, 0.4]])}
    norms = clip_deltas(d, 1.0)
    torch.testing.assert_close(norms, torch.tensor([5.0, 0.5]))
    torch.testing.assert_close(d["a"], torch.tensor([[0.6, 0.8], [0.3, 0.4]]), atol=1e-6, rtol=0)


@pytest.mark.parametrize("learn_upper", [False, True])
def test_upper_recurrent_weights_learn_only_when_asked(learn_upper):
    cfg = ModelConfig([6, 4, 3], [2.0, 4.0, 8.0], [1e-2, 5e-4, 5e-6], n_classes=2, output_dim=2, activation="leaky_relu")
    net = release_init(cfg, [0, 1])
    W1, W2, W0 = (net.W_r[i].detach().clone() for i in (1, 2, 0))
    C, y = torch.eye(2)[None], torch.randn(1, 2, 5, 2)
    rule = ReleaseRule(net, C, y, epochs=5, rc=ReleaseConfig(learn_upper_recurrent=learn_upper))
    for e in range(5):
        rule.epoch(e)
    assert not torch.equal(net.W_r[0], W0)
    assert torch.equal(net.W_r[1], W1) != learn_upper
    assert torch.equal(net.W_r[2], W2) != learn_upper


def test_alpha_zero_updates_only_the_output_weights():
    net = small_net()
    C, y = torch.eye(2, dtype=torch.float64)[None], torch.randn(1, 2, 3, 2, dtype=torch.float64) * 0.1
    out = local_pass(net, C, y, 0.0, clamp=100.0)
    for k, v in out.deltas.items():
        assert bool(v.any()) == (k in ("W_o", "b_o")), k


def test_reference_recognition_step_matches_a_hand_computation():
    from cernet_cli.inference.release import local_c_delta

    net = small_net(seed=2)
    W = {k: v.detach()[0].numpy() for k, v in net.named_parameters()}
    rng = np.random.default_rng(3)
    C = rng.normal(0, 0.05, (2, 2))
    y = rng.normal(0, 0.5, (2, 3, 2))
    w = np.full(3, 1 / 3)
    ax, ah = net.cfg.alpha[0], 0.05
    want = np.zeros((2, 2))
    for b in range(2):  # open loop from zero, errors propagated up
        hq0, hq1, acc = np.zeros(3), np.zeros(2), np.zeros(2)
        for t in range(3):
            hp1 = (1 - 1 / 3) * hq1 + (W["W_r.1"] @ lrelu(hq1) + W["b_r.1"] + W["W_c"] @ C[b]) / 3
            hp0 = 0.5 * hq0 + 0.5 * (W["W_r.0"] @ lrelu(hq0) + W["b_r.0"] + W["W_hh.0"] @ lrelu(hp1))
            eps = W["W_o"] @ lrelu(hp0) + W["b_o"] - y[b, t]
            e0 = ax * dlrelu(hp0) * (W["W_o"].T @ eps)
            e1 = ah * dlrelu(hp1) * (W["W_hh.0"].T @ e0)
            acc += w[t] * e1
            hq0, hq1 = hp0, hp1
        want[b] = W["W_c"].T @ acc
    dC, pred = local_c_delta(net, torch.as_tensor(C), torch.as_tensor(y), torch.as_tensor(w), ah)
    # (the model keeps 1/tau at float32 precision, hence rtol 1e-6)
    np.testing.assert_allclose(dC.numpy(), want, rtol=1e-6, atol=1e-14)
    assert pred.shape == (2, 3, 2)


# --- the named settings and the engine ---------------------------------------------------------------
def test_the_release_settings_set_the_released_fields():
    from cernet_cli.inference.config import named_config

    multi, single = named_config("release", 3), named_config("release", 1)
    assert (multi.alpha_c, single.alpha_c) == (1000.0, 40.0)
    assert multi.c_step == "local" and multi.param == "raw" and multi.optimizer == "sgd" and multi.regen == "zero"
    assert multi.iters == 15 and multi.window >= 10_000 and multi.c_std == 0.05
    assert named_config("release", 3, alpha_c=5.0).alpha_c == 5.0
    assert named_config("default", 3).c_step == "grad"
    with pytest.raises(ValueError, match="regen"):
        named_config("release", 3, regen="open")
    with pytest.raises(ValueError, match="default, paper, release"):
        named_config("reference", 3)  # the release's old name is gone


def test_engine_takes_the_released_step_on_raw_c():
    """One control step of the engine with the release settings = 15 local steps of -alpha_c * delta."""
    from cernet_cli.inference.config import named_config
    from cernet_cli.inference.reconstruction import PastReconstruction
    from cernet_cli.inference.release import local_c_delta

    class Mem:  # what the engine reads of a motor memory
        steps = 3

    mem = Mem()
    mem.net = small_net(seed=4).float()
    cfg = named_config("release", 2, iters=3, alpha_c=100.0)
    eng = PastReconstruction(mem, 2, cfg, T=3)
    C = C0 = eng.C.clone()
    y = torch.randn(2, 2) * 0.5
    eng.observe(y)
    for _ in range(3):  # by hand: whole past = the one step so far, weight 1
        d, _ = local_c_delta(mem.net, C, y[:, None], torch.ones(1), 0.05)
        C = C - 100.0 * d
    torch.testing.assert_close(eng.C, C)
    assert float((eng.C - C0).abs().max()) > 1e-4  # the step did move C


# --- `cernet train --rule release`: the API and the CLI switches -----------------------------------
def toy_data(tmp_path, K=3, T=25):
    from cernet_cli.data.dataset import Dataset, save_dataset

    t = np.linspace(0, 1, T)
    trajs = np.stack(
        [
            np.stack(
                [0.3 + 0.05 * np.cos(2 * np.pi * (k + 1) * t), 0.15 + 0.05 * np.sin(2 * np.pi * t * (k + 1)), -0.4 + 0.01 * t], -1
            )
            for k in range(K)
        ]
    )
    return save_dataset(Dataset(trajs, list("abc"[:K]), 0.05, {"source": "toy"}), tmp_path / "toy.npz")


def cli_train(tmp_path, name, *args, epochs=4, seeds=2):
    from typer.testing import CliRunner

    from cernet_cli.cli import app

    out = tmp_path / name
    r = CliRunner().invoke(
        app,
        [
            "train",
            "--data",
            str(toy_data(tmp_path)),
            "--preset",
            "D",
            "--seeds",
            str(seeds),
            "--epochs",
            str(epochs),
            "--out",
            str(out),
            "--json",
            str(out / "summary.json"),
            "--threads",
            "1",
            *args,
        ],
    )
    return r, out


def weights(out, seed):
    from cernet_cli.model.checkpoint import load_checkpoint

    net, meta = load_checkpoint(out, seed=seed)
    return {k: v.detach()[0] for k, v in net.named_parameters()}, meta


def test_cli_release_run_reports_both_losses_and_freezes_upper_w_r(tmp_path):
    import json

    r, out = cli_train(tmp_path, "ref", "--rule", "release", "--first-seed", "1")
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["rule"] == "release" and s["activation"] == "leaky_relu" and [x["seed"] for x in s["seeds"]] == [1, 2]
    for row in s["seeds"]:
        assert 0 < row["min_loss"] < row["min_loss_released"]  # ours: 0.5 eps^2 (+ tiny alpha terms)
    W, meta = weights(out, 2)
    assert len(meta["loss_history_released"]) == 4 and meta["training"]["kept"] == "last"
    assert meta["training"]["alpha_x_zero_at_epoch"] == 3  # round(0.8 * 4)
    init = release_init(ModelConfig.from_preset("D", activation="leaky_relu", n_classes=3), [2])
    assert torch.equal(W["W_r.1"], init.W_r[1].detach()[0]) and torch.equal(W["W_r.2"], init.W_r[2].detach()[0])
    assert not torch.equal(W["W_r.0"], init.W_r[0].detach()[0])
    assert not torch.equal(W["W_hh.1"], init.W_hh[1].detach()[0])  # upper W_hh, b_r, W_c do learn
    r, out = cli_train(tmp_path, "upper", "--rule", "release", "--first-seed", "1", "--learn-upper-recurrent")
    assert r.exit_code == 0, r.output
    W, _ = weights(out, 2)
    assert not torch.equal(W["W_r.1"], init.W_r[1].detach()[0])


def test_cli_release_switches_switch(tmp_path):
    import json

    from cernet_cli.training.parts import init_ensemble

    cfg = ModelConfig.from_preset("D", activation="leaky_relu", n_classes=3)
    # --keep best after one epoch keeps the initial weights: which init is visible
    for init, make in (("release", release_init), ("default", init_ensemble)):
        r, out = cli_train(tmp_path, f"init_{init}", "--rule", "release", "--init", init, "--keep", "best", epochs=1, seeds=1)
        assert r.exit_code == 0, r.output
        W, _ = weights(out, 0)
        torch.testing.assert_close(W["W_o"], make(cfg, [0]).W_o.detach()[0])
    r, out = cli_train(tmp_path, "last", "--rule", "release", "--keep", "last", epochs=1, seeds=1)
    W, _ = weights(out, 0)
    assert not torch.equal(W["W_o"], release_init(cfg, [0]).W_o.detach()[0])
    hist, W = {}, {}
    for name, args in (
        ("base", []),
        ("nodecay", ["--no-alpha-x-decay"]),
        ("mean", ["--mean-deltas"]),
        ("noclamp", ["--no-clamp", "--alpha-h", "0.5"]),
    ):
        r, out = cli_train(tmp_path, name, "--rule", "release", *args, epochs=6, seeds=1)
        assert r.exit_code == 0, r.output
        s = json.loads((out / "run.json").read_text())
        W[name], meta = weights(out, 0)
        hist[name] = meta["loss_history_released"]
        assert s["release"]["alpha_x_decay"] is (name != "nodecay")
        assert s["release"]["mean_deltas"] is (name == "mean")
    assert hist["nodecay"][:1] == hist["base"][:1] and hist["nodecay"][-1] != hist["base"][-1]
    # Adam is nearly blind to the deltas' scale: averaging changes the steps only through Adam's eps
    assert not torch.equal(W["mean"]["W_o"], W["base"]["W_o"])
    assert hist["noclamp"] != hist["base"]


def test_cli_options_of_one_rule_are_refused_by_the_other(tmp_path):
    r, _ = cli_train(tmp_path, "a", "--learn-upper-recurrent", epochs=1, seeds=1)
    assert r.exit_code != 0 and "--rule release" in r.output
    r, _ = cli_train(tmp_path, "b", "--keep", "last", epochs=1, seeds=1)
    assert r.exit_code != 0
    r, _ = cli_train(tmp_path, "c", "--rule", "release", "--lr", "1e-3", epochs=1, seeds=1)
    assert r.exit_code != 0 and "--rule bptt" in r.output
    r, out = cli_train(tmp_path, "d", epochs=2, seeds=1)  # the default rule is still BPTT
    assert r.exit_code == 0, r.output
    import json

    s = json.loads((out / "summary.json").read_text())
    assert s["activation"] == "tanh" and s["lr"] == 3e-3 and "rule" not in s


def test_api_interrupt_writes_the_release_checkpoints(tmp_path):
    import json

    from cernet_cli.training.config import ReleaseConfig, TrainConfig
    from cernet_cli.training.loop import train

    def stop(done, loss, best):
        if done == 3:
            raise KeyboardInterrupt

    res = train(
        TrainConfig(preset="A", seeds=2, epochs=50, rule=ReleaseConfig()), toy_data(tmp_path), out=tmp_path / "run", progress=stop
    )
    assert res.interrupted and res.epochs_done == 3
    meta = json.loads((tmp_path / "run" / "seed_01.json").read_text())
    assert meta["epochs_done"] == 3 and len(meta["loss_history"]) == 3
    assert meta["min_loss_released"] == pytest.approx(min(meta["loss_history_released"]), rel=1e-6)


def test_cli_infer_settings_release_runs_the_local_rule(tmp_path):
    import json

    from typer.testing import CliRunner

    from cernet_cli.cli import app

    r, out = cli_train(tmp_path, "model", "--rule", "release", epochs=3, seeds=1)
    assert r.exit_code == 0, r.output
    runner = CliRunner()
    res = {}
    for named, extra in (("release", []), ("release", ["--alpha-c", "7"]), ("default", [])):
        js = tmp_path / f"{named}{len(extra)}.json"
        r = runner.invoke(
            app,
            [
                "infer",
                "--model",
                str(out),
                "--from",
                str(tmp_path / "toy.npz"),
                "--settings",
                named,
                "--iters",
                "2",
                "--no-dtw",
                "--json",
                str(js),
                *extra,
            ],
        )
        assert r.exit_code == 0, r.output
        res[named + str(len(extra))] = json.loads(js.read_text())["config"]
    ref, ref7, default = res["release0"], res["release2"], res["default0"]
    assert ref["c_step"] == "local" and ref["alpha_c"] == 1000.0 and ref["param"] == "raw" and ref["iters"] == 2
    assert ref7["alpha_c"] == 7.0 and ref7["c_step"] == "local"  # an option given wins over the named settings
    assert default["c_step"] == "grad" and default["optimizer"] == "adam"
