"""The online C refinement (inference/refine.py): its gradient against autograd through
CERNet.forward and a differentiable DTW, the compiled DTW against dtaidistance, and that it
lowers the prefix loss and reaches a take between two stored ones."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cernet_cli.inference import config as Cfg
from cernet_cli.inference import costs as Costs
from cernet_cli.inference import hypotheses as Hyp
from cernet_cli.inference import recognisers as Rec
from cernet_cli.inference import refine as R
from cernet_cli.inference.config import InferConfig
from cernet_cli.model.network import CERNet, ModelConfig


def _net(nodes, activation="tanh", K=4, seed=0):
    torch.manual_seed(seed)
    N = len(nodes)
    cfg = ModelConfig(nodes, [2.0, 3.0, 5.0][:N], [0.3, 0.2, 0.1][:N], n_classes=K, activation=activation)
    return CERNet(cfg, ensemble=1).double()


def _torch_loss(net, C, C0, fy, T, w, band, prior):
    """n * L(C) by autograd: the network's open-loop generation, the features, a DTW whose
    minimum is torch.min (its gradient flows along the optimal path)."""
    X = net(C.unsqueeze(0).unsqueeze(0), steps=T)[0][0, 0]
    v = torch.cat([torch.zeros_like(X[:1]), X[1:] - X[:-1]])
    fg = torch.cat([X, w * v], -1)
    n = len(fy)
    bw = band or n
    inf = torch.tensor(float("inf"), dtype=torch.float64)
    D = [[inf] * (n + 1) for _ in range(n + 1)]
    D[0][0] = torch.tensor(0.0, dtype=torch.float64)
    for i in range(1, n + 1):
        for j in range(max(1, i - bw), min(n, i + bw) + 1):
            D[i][j] = torch.stack([D[i - 1][j - 1], D[i - 1][j], D[i][j - 1]]).min() + ((fy[i - 1] - fg[j - 1]) ** 2).sum()
    return D[n][n] + n * prior * ((C - C0) ** 2).sum()


@pytest.mark.parametrize("activation", ["tanh", "leaky_relu"])
@pytest.mark.parametrize("nodes", [[6], [7, 5, 3]])
@pytest.mark.parametrize("band", [0, 3])
def test_refinement_gradient_matches_autograd(activation, nodes, band):
    net = _net(nodes, activation)
    rng = np.random.default_rng(1)
    T, n, w, prior = 16, 11, 2.0, 0.05
    C0 = np.eye(4)[1]
    C = C0 + 0.3 * rng.normal(size=4)
    y = np.cumsum(rng.normal(0, 0.1, (n, 3)), axis=0)
    fy = R.template_features(y, w)
    kn = R.Network(net)
    total, dC, X, _ = R.prefix_loss(kn, C, C0, fy, T, R.PrefixLoss(w, band, prior))
    Ct = torch.tensor(C, requires_grad=True)
    ref = _torch_loss(net, Ct, torch.tensor(C0), torch.tensor(fy), T, w, band, prior)
    (ref / n).backward()
    assert total == pytest.approx(float(ref.detach()), rel=1e-10)
    with torch.no_grad():
        np.testing.assert_allclose(X, net(Ct.detach()[None, None], steps=T)[0][0, 0].numpy(), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dC, Ct.grad.numpy(), rtol=1e-8, atol=1e-11)
    # and a central finite difference of the compiled loss itself (the DTW path does not change)
    e = 1e-6
    fd = [
        (
            R.prefix_loss(kn, C + e * d, C0, fy, T, R.PrefixLoss(w, band, prior), want=False)[0]
            - R.prefix_loss(kn, C - e * d, C0, fy, T, R.PrefixLoss(w, band, prior), want=False)[0]
        )
        / (2 * e * n)
        for d in np.eye(4)
    ]
    np.testing.assert_allclose(dC, fd, rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("band", [0, 4])
def test_compiled_dtw_is_dtaidistance(band):
    from dtaidistance import dtw_ndim

    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(20, 6)), rng.normal(size=(25, 6))
    kn = R.Network(_net([5]))
    for n in (1, 7, 20):
        cost, _ = kn.dtw(np.ascontiguousarray(a[:n]), np.ascontiguousarray(b), n, band, False)
        ref = dtw_ndim.distance(a[:n], b[:n], window=band + 1 if band else None, use_c=True) ** 2
        assert cost == pytest.approx(ref, rel=1e-9)


def _between_case(refine=2, refine_prior=1e-3, **kw):
    """An untrained network with two stored takes of class 'a' (C = 2 e_a +- d) and one of 'b';
    the query is the generation of the take halfway between the two of 'a', slowed a little."""
    from cernet_cli.model.memory import MotorMemory

    net = _net([20, 8], K=3, seed=3).float()
    T = 40
    mem = MotorMemory(net, {"classes": ["a", "b", "c"], "scaler": {"lo": -1.0, "hi": 1.0}, "steps": T})
    d = np.array([0.0, 0.0, 1.5])
    C = np.stack([2 * np.eye(3)[0] + d, 2 * np.eye(3)[0] - d, 2 * np.eye(3)[1]])
    cfg = InferConfig(refine=refine, refine_prior=refine_prior, velocity_weight=2.0, **kw)
    hyp = Hyp.Hypotheses(mem, C, np.array([0, 0, 1]), T, cfg)
    mid = Hyp.generate(mem, 2 * np.eye(3)[:1], T)[0]
    t = np.clip(np.arange(T) * 0.93, 0, T - 1)  # the person is 7 % slower
    y = np.stack([np.interp(t, np.arange(T), mid[:, i]) for i in range(3)], -1)
    return mem, cfg, hyp, y


def test_refinement_reaches_a_take_between_two_stored_ones():
    mem, cfg, hyp, y = _between_case()
    base = Costs.batch_costs(hyp.__class__(mem, hyp.C, hyp.cls, hyp.T, Cfg.InferConfig(velocity_weight=2.0)), y[None])[0]
    run = Costs.running_cost(hyp, 1)
    refined = np.stack([run.observe(y[None, t]) for t in range(len(y))])[:, 0]
    n = len(y) - 1
    assert refined[n, 0] < 0.5 * base[n, 0]  # class a: well below its best stored take
    assert np.all(refined <= base + 1e-9)  # never worse than the stored takes
    tr = run.trials[0]
    assert tr.accepted > 0 and any(s.k == 0 and s.steps for s in tr.slots)
    # the refined vector lies near the take between the two stored ones, and stays class a
    s = next(s for s in tr.slots if s.k == 0)
    start = min(np.linalg.norm(c - 2 * np.eye(3)[0]) for c in hyp.C[:2])
    assert np.linalg.norm(s.C - 2 * np.eye(3)[0]) < start
    assert refined[n].argmin() == 0


def test_refinement_live_equals_batch():
    mem, cfg, hyp, y = _between_case()
    x = mem.scaler.from_norm(np.stack([y, y[::-1]]))
    res = Rec.synthesis_batch(mem, x, cfg, None)  # one-hot hypotheses, batch of two
    assert res.hypotheses["refine"]["accepted"] > 0
    off = Rec.synthesis_batch(mem, x, Cfg.InferConfig(velocity_weight=2.0), None)
    assert np.all(res.cost_history <= off.cost_history + 1e-6) and np.any(res.cost_history < off.cost_history - 1e-6)
    rec = Rec.SynthesisRecogniser(mem, cfg, len(y), None)
    steps = [rec.observe(v) for v in x[1]]
    assert np.allclose(np.stack([s.C for s in steps]), res.C_history[1], atol=1e-5)
    assert steps[-1].past is not None and len(steps[-1].past) > 0


def test_refine_settings_are_checked():
    with pytest.raises(ValueError):
        Cfg.InferConfig(refine=1, cost="grid")
    with pytest.raises(ValueError):
        Cfg.InferConfig(refine=-1)
    assert Costs.refine_settings(Cfg.InferConfig()) is None
    assert Costs.refine_settings(Cfg.InferConfig(refine=2))["steps"] == 2
