"""Past-reconstruction inference: gradients, optimisers, regeneration modes, the online API,
the statistics and the DTW peer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from cernet_cli.inference.config import InferConfig
from cernet_cli.inference.reconstruction import PastReconstruction, Recogniser, infer_batch
from cernet_cli.model.bptt import Want, loss_and_grads
from cernet_cli.model.memory import MotorMemory, load_model
from cernet_cli.model.network import CERNet, ModelConfig

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "reachy_alphabet_26x100x3.npy"
LETTERS = "abcdo"


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    """A small model (preset D) trained on 5 letters of the paper data, cached for the session."""
    if not DATA.exists():
        pytest.skip("paper data ../shared/data/reachy_alphabet_26x100x3.npy not found")
    from cernet_cli.data.dataset import import_raw_npy
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    torch.set_num_threads(1)
    ds = import_raw_npy(DATA).select(LETTERS)
    out = tmp_path_factory.mktemp("infer_model")
    train(TrainConfig(preset="D", epochs=250, save_every=None, rule=BPTTConfig(lr=1e-2)), ds, out=out)
    return load_model(out), ds


def random_mem(preset="D", K=4, activation="tanh"):
    cfg = ModelConfig.from_preset(preset, n_classes=K, activation=activation)
    net = CERNet(cfg, 1, generator=torch.Generator().manual_seed(1))
    meta = {"classes": list("abcdefghijklmnopqrstuvwxyz"[:K]), "scaler": {"lo": -0.5, "hi": 0.5}, "steps": 30}
    return MotorMemory(net, meta)


def test_window_gradient_matches_autograd():
    """dL/dC of the mean window loss from a stored state == autograd through CERNet.forward."""
    mem = random_mem()
    net = mem.net
    g = torch.Generator().manual_seed(0)
    B, L = 3, 12
    C = torch.randn(1, B, 4, generator=g) * 0.3
    y = torch.randn(1, B, L, 3, generator=g) * 0.4
    h0 = [torch.randn(1, B, h, generator=g) * 0.2 for h in net.cfg.nodes]
    for feedback in (False, True):
        Cg = C.clone().requires_grad_(True)
        _, terms, _ = net(Cg, y if feedback else None, steps=L, h0=h0)
        if not feedback:
            pred, _, _ = net(Cg, steps=L, h0=h0)
            terms = 0.5 * (pred - y).pow(2).sum(-1)
        (terms.mean(dim=2).sum()).backward()
        want = Want(want_params=False, want_C=True, feedback=feedback)
        _, _, dC, _ = loss_and_grads(net, C, y, want, h0=h0, weight=torch.full((L,), 1.0 / L))
        assert torch.allclose(dC, Cg.grad, rtol=1e-4, atol=1e-6), feedback


@pytest.mark.parametrize("activation", ["tanh", "leaky_relu"])
def test_numba_kernel_matches_torch(activation):
    pytest.importorskip("numba")
    from cernet_cli.model.kernels import NumbaWindow

    mem = random_mem("D", activation=activation)
    net = mem.net
    g = torch.Generator().manual_seed(2)
    B, L = 2, 10
    C = torch.randn(B, 4, generator=g) * 0.3
    y = torch.randn(B, L, 3, generator=g) * 0.4
    h0 = [torch.randn(B, h, generator=g) * 0.2 for h in net.cfg.nodes]
    w = torch.full((L,), 1.0 / L)
    nw = NumbaWindow(net)
    for feedback in (False, True):
        loss, _, dC, pred = loss_and_grads(
            net,
            C.unsqueeze(0),
            y.unsqueeze(0),
            Want(want_params=False, want_C=True, feedback=feedback),
            h0=[s.unsqueeze(0) for s in h0],
            weight=w,
        )
        l2, dC2, p2 = nw.batch(C, y, h0, w, feedback)
        assert torch.allclose(dC[0], dC2, rtol=1e-4, atol=1e-7)
        assert torch.allclose(pred[0], p2, atol=1e-5)
        assert abs(float(loss[0]) - float(l2.sum())) < 1e-5


def test_config_checks():
    with pytest.raises(ValueError):
        InferConfig(optimizer="lbfgs")
    with pytest.raises(ValueError):
        InferConfig(window=0)
    with pytest.raises(ValueError):
        InferConfig(alpha_c=-1)
    assert InferConfig().alpha_c == 2.5e-2 and InferConfig().window == 50 and InferConfig().iters == 15
    p = InferConfig.paper()
    assert (p.optimizer, p.param, p.regen, p.alpha_c) == ("sgd", "raw", "zero", 2.5e-2)


def test_c_start_is_seeded_noise():
    mem = random_mem()
    a = PastReconstruction(mem, 50, InferConfig(seed=3)).C
    b = PastReconstruction(mem, 50, InferConfig(seed=3)).C
    c = PastReconstruction(mem, 50, InferConfig(seed=4)).C
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert 0.08 < float(a.std()) < 0.12 and abs(float(a.mean())) < 0.03


@pytest.mark.parametrize("regen", ["zero", "open", "feedback"])
def test_regen_modes_differ_and_window_is_bounded(regen):
    """Each mode steps C; 'open'/'feedback' regenerate only W steps, 'zero' the whole past."""
    mem = random_mem()
    y = torch.randn(2, 20, 3) * 0.3
    cfg = InferConfig(regen=regen, window=5, iters=2, alpha_c=0.1, optimizer="norm")
    eng = PastReconstruction(mem, 2, cfg, T=20)
    C0 = eng.C.clone()
    for t in range(20):
        eng.observe(y[:, t])
    steps_per_trial = eng.window_steps / 2
    if regen == "zero":
        assert steps_per_trial == 2 * sum(t + 1 for t in range(20))
    else:
        assert steps_per_trial == 2 * sum(min(t, 5) + 1 for t in range(20))
    # normalised steps: every iteration moves C by exactly alpha_c
    assert float((eng.C - C0).norm(dim=1).max()) <= 0.1 * 40 + 1e-4
    assert float((eng.C - C0).norm(dim=1).min()) > 0.05


def test_update_every_k_and_optimisers_move_c_differently():
    mem = random_mem()
    y = torch.randn(1, 10, 3) * 0.3
    finals = {}
    for opt in ("sgd", "adam", "norm"):
        eng = PastReconstruction(mem, 1, InferConfig(optimizer=opt, alpha_c=0.05, iters=3, every=3, window=5), T=10)
        for t in range(10):
            eng.observe(y[:, t])
        assert eng.window_steps == 3 * sum(t + 1 for t in (0, 3, 6, 9))  # zero mode: all of [0, t]
        finals[opt] = eng.C.clone()
    assert not torch.allclose(finals["sgd"], finals["adam"])
    assert not torch.allclose(finals["adam"], finals["norm"])


def test_restarts_report_lowest_mse():
    mem = random_mem()
    eng = PastReconstruction(mem, 2, InferConfig(restarts=3, iters=1, window=4), T=6)
    for t in range(6):
        eng.observe(torch.randn(2, 3) * 0.3)
    best = eng.best()
    m = eng.mse.view(2, 3)
    assert torch.equal(eng.mse[best], m.min(dim=1).values)


def test_recogniser_online_api(trained):
    mem, ds = trained
    rec = Recogniser(mem, InferConfig(optimizer="adam", alpha_c=0.1, param="softmax", iters=4, every=2, horizon=7))
    traj = ds.trajectories[ds.labels.index("o")]
    rng = np.random.default_rng(0)
    for x in traj + rng.normal(0, 0.003, traj.shape):
        r = rec.observe(x)
    assert r.t == len(traj) - 1 and r.C.shape == (5,) and sorted(r.top) == list(range(5))
    assert abs(r.C.sum() - 1) < 1e-5 and r.C.min() >= 0  # softmax: C on the simplex
    assert r.future.shape == (7, 3) and np.all(np.abs(r.future) < 2)
    assert r.labels[0] == mem.classes[int(np.argmax(r.C))] and r.mse >= 0
    assert r.top1 == "o"


def test_batch_recognises_noisy_training_letters(trained):
    """Adam on C = softmax(z) recognises noisy copies of the training letters; the paper's plain
    sgd with alpha_c = 2.5e-2 barely moves C (docs/inference.md, the optimiser section)."""
    mem, ds = trained
    rng = np.random.default_rng(1)
    trials = np.repeat(ds.trajectories, 2, axis=0) + rng.normal(0, 0.01, (10, 100, 3))
    truth = np.repeat(np.arange(5), 2)
    good = infer_batch(mem, trials, InferConfig(optimizer="adam", alpha_c=0.1, param="softmax", iters=4, every=2))
    assert np.mean(good.top1 == truth) >= 0.8
    assert good.C_history.shape == (10, 100, 5) and good.mse_history.shape == (10, 100)
    paper = infer_batch(mem, trials[:4], InferConfig.paper(iters=4, every=5))
    moved = np.linalg.norm(paper.C - paper.C_history[:, 0], axis=1)
    assert moved.mean() < 0.1  # C0 itself has norm ~0.2
    assert np.all(good.C.max(axis=1) > 0.5)  # Adam: C close to a one-hot


def test_statistics_and_figures(tmp_path):
    from cernet_cli.metrics.recognition import accuracy, auroc, groups, summarise
    from cernet_cli.report.recognition_figures import write_figures

    rng = np.random.default_rng(0)
    K, B, T = 4, 40, 10
    truth = np.arange(B) % K
    Ch = rng.normal(0, 0.1, (B, T, K))
    Ch[np.arange(30), :, truth[:30]] += 1.0  # 30 right
    Ch[np.arange(30, 40), :, (truth[30:] + 1) % K] += 1.0  # 10 wrong ...
    Ch[np.arange(30, 35), :, truth[30:35]] += 0.5  # ... 5 of them second
    Ch[np.arange(35, 40), :, (truth[35:] + 2) % K] += 0.5  # ... 5 third
    mse = np.where(np.arange(B) < 30, 0.01, 0.05) + rng.uniform(0, 0.001, B)
    s = summarise(Ch, mse, truth, list("abcd"))
    assert s["top1"] == pytest.approx(np.mean(np.argmax(Ch[:, -1], 1) == truth))
    assert s["top1"] == 0.75 and s["top2"] == 35 / 40
    assert [s["confidence"]["groups"][k]["n"] for k in ("top1_correct", "top2_correct", "incorrect")] == [30, 5, 5]
    assert np.sum(s["confusion"]["matrix"]) == B
    assert s["confidence"]["auroc_top1_correct"] == 1.0
    assert s["confidence"]["mann_whitney_u"]["top1_vs_incorrect"]["p"] < 1e-3
    g = groups(Ch[:, -1], truth)
    assert (g == 0).sum() == round(s["top1"] * B)
    assert auroc(np.array([1.0, 2.0]), np.array([0.0])) == 1.0
    assert auroc(np.array([0.0]), np.array([1.0, 2.0])) == 0.0
    assert accuracy(np.eye(3), np.array([0, 1, 2]))["top1"] == 1.0
    figs = write_figures(tmp_path, Ch, mse, truth, list("abcd"), s, {0.5: 0.4, 1.0: 0.9})
    assert all(p.exists() and p.stat().st_size > 5000 and p.read_bytes()[:4] == b"\x89PNG" for p in figs)


def test_dtw_nearest_neighbour_prefix_and_open_end():
    from cernet_cli.baselines.dtw_nn import classify, evaluate

    t = np.linspace(0, 1, 60)[:, None]
    templates = np.stack([np.hstack([t, 0 * t, 0 * t]), np.hstack([t, t, 0 * t]), np.hstack([0 * t, t**2, t])])
    rng = np.random.default_rng(0)
    trials = templates[[0, 1, 2, 1]] + rng.normal(0, 0.01, (4, 60, 3))
    truth = np.array(["a", "b", "c", "b"])
    for mode in ("prefix", "open_end"):
        t1, t2 = classify(trials, templates, ["a", "b", "c"], 0.5, mode)
        assert list(t1) == list(truth) and all(x != y for x, y in zip(t1, t2))
    res = evaluate(trials, truth, templates, ["a", "b", "c"], fractions=(0.25, 1.0))
    assert [r["fraction"] for r in res] == [0.25, 1.0] and res[1]["top1"] == 1.0
    with pytest.raises(ValueError):
        classify(trials, templates, ["a", "b", "c"], 0.5, "closed")


def test_auto_kernel_is_numba_for_one_live_trial_and_torch_for_batches():
    pytest.importorskip("numba")
    mem = random_mem("D")
    assert InferConfig().kernel == "auto"
    assert PastReconstruction(mem, 1, InferConfig()).kernel == "numba"  # a live Recogniser
    assert PastReconstruction(mem, 4, InferConfig()).kernel == "torch"
    assert PastReconstruction(mem, 1, InferConfig(restarts=3)).kernel == "torch"
    assert PastReconstruction(mem, 1, InferConfig(kernel="torch")).kernel == "torch"
