"""The equations of the paper's Sec. 3.1 (Eqs. 2-7; cernet_cli/model/network.py), pinned down."""

import pytest
import torch

from cernet_cli.constants import PRESETS, get_preset
from cernet_cli.model.network import CERNet, ModelConfig, n_params

SPEC_COUNTS = {"A": 4003, "B": 27003, "C": 99003, "D": 4036, "E": 23063, "F": 88313}


@pytest.mark.parametrize("pid", list(PRESETS))
def test_parameter_counts_follow_the_equations(pid):
    cfg = ModelConfig.from_preset(pid)
    assert n_params(cfg) == SPEC_COUNTS[pid]
    net = CERNet(cfg, ensemble=3)
    assert sum(p.numel() for p in net.parameters()) == 3 * SPEC_COUNTS[pid]


def test_presets_by_letter_and_name():
    assert get_preset("F").name == "multi-large"
    assert get_preset("multi-large").id == "F"
    assert get_preset("a").nodes == (50,)
    with pytest.raises(ValueError, match="unknown preset"):
        get_preset("G")


def test_custom_config_is_checked():
    with pytest.raises(ValueError):
        ModelConfig([10, 5], [10.0], [0.01, 0.01])
    with pytest.raises(ValueError):
        ModelConfig([10], [10.0], [0.01], activation="relu")


def _net(nodes=(7, 5, 3), E=2, act="tanh", seed=0):
    torch.manual_seed(seed)
    cfg = ModelConfig(list(nodes), [2.0, 4.0, 8.0][: len(nodes)], [0.5, 0.3, 0.2][: len(nodes)], n_classes=4, activation=act)
    return CERNet(cfg, ensemble=E).double()


def _state(net, B):
    return [torch.randn(net.E, B, n, dtype=torch.float64) for n in net.cfg.nodes]


def test_layer_order_and_shapes():
    net = _net()
    B = 3
    h = _state(net, B)
    C = torch.randn(B, 4, dtype=torch.float64)
    out = net.step(h, net.class_drive(C), torch.randn(net.E, B, 3, dtype=torch.float64))
    assert [t.shape for t in out.h_p] == [(2, B, 7), (2, B, 5), (2, B, 3)]
    assert out.x.shape == (2, B, 3) and out.eps.shape == (2, B, 3)
    assert [t.shape for t in out.e] == [(2, B, 7), (2, B, 5), (2, B, 3)]
    assert net.W_hh[0].shape == (2, 7, 5) and net.W_c.shape == (2, 3, 4) and net.W_o.shape == (2, 3, 7)


def test_priors_are_computed_top_down_with_the_upper_prior_at_the_same_step():
    net = _net(E=1)
    h = _state(net, 2)
    C = torch.randn(2, 4, dtype=torch.float64)
    h_p, x = net.predict(h, net.class_drive(C))
    f = torch.tanh
    k = [1 / t for t in net.cfg.tau]
    top = (1 - k[2]) * h[2] + k[2] * (f(h[2]) @ net.W_r[2][0].T + net.b_r[2][0] + C @ net.W_c[0].T)
    mid = (1 - k[1]) * h[1] + k[1] * (f(h[1]) @ net.W_r[1][0].T + net.b_r[1][0] + f(top) @ net.W_hh[1][0].T)
    bot = (1 - k[0]) * h[0] + k[0] * (f(h[0]) @ net.W_r[0][0].T + net.b_r[0][0] + f(mid) @ net.W_hh[0][0].T)
    for got, want in zip(h_p, [bot, mid, top]):
        torch.testing.assert_close(got, want)
    torch.testing.assert_close(x, f(bot) @ net.W_o[0].T + net.b_o[0])


def test_no_observation_posterior_equals_prior():
    net = _net()
    h = _state(net, 2)
    out = net.step(h, net.class_drive(torch.randn(2, 4, dtype=torch.float64)), None)
    for p, q in zip(out.h_p, out.h_q):
        assert p is q
    assert out.eps is None


@pytest.mark.parametrize("act", ["tanh", "leaky_relu"])
def test_bottom_posterior_is_a_gradient_step_on_the_prediction_error(act):
    """h_q[0] = h_p[0] - alpha_0 * d(0.5||eps||^2)/d h_p[0], checked by central finite differences."""
    net = _net(act=act, E=1)
    h = _state(net, 1)
    cd = net.class_drive(torch.randn(1, 4, dtype=torch.float64))
    h_p, x = net.predict(h, cd)
    y = torch.randn(1, 1, 3, dtype=torch.float64)
    h_q, eps, e = net.correct(h_p, x, y)

    def half_sq_err(hp0):
        xx = net.f(hp0) @ net.W_o[0].T + net.b_o[0]
        return 0.5 * ((xx - y[0]) ** 2).sum()

    hp0 = h_p[0][0].detach().clone()
    grad = torch.zeros_like(hp0)
    step = 1e-6
    for j in range(hp0.shape[-1]):
        d = torch.zeros_like(hp0)
        d[0, j] = step
        grad[0, j] = (half_sq_err(hp0 + d) - half_sq_err(hp0 - d)) / (2 * step)
    alpha0 = net.cfg.alpha[0]
    torch.testing.assert_close(h_q[0][0], hp0 - alpha0 * grad, rtol=1e-6, atol=1e-9)
    torch.testing.assert_close(e[0][0], alpha0 * grad, rtol=1e-6, atol=1e-9)


def test_upper_posteriors_follow_the_error_passed_up():
    net = _net(E=1)
    h = _state(net, 2)
    h_p, x = net.predict(h, net.class_drive(torch.randn(2, 4, dtype=torch.float64)))
    y = torch.randn(1, 2, 3, dtype=torch.float64)
    h_q, eps, e = net.correct(h_p, x, y)
    S1 = e[0] @ net.W_hh[0]
    want = h_p[1] - net.cfg.alpha[1] * (1 - torch.tanh(h_p[1]) ** 2) * S1
    torch.testing.assert_close(h_q[1], want)
    S2 = e[1] @ net.W_hh[1]
    torch.testing.assert_close(h_q[2], h_p[2] - net.cfg.alpha[2] * (1 - torch.tanh(h_p[2]) ** 2) * S2)
    for n in range(3):
        torch.testing.assert_close(e[n], h_p[n] - h_q[n])


def test_activation_switch_changes_the_dynamics():
    a, b = _net(act="tanh", E=1), _net(act="leaky_relu", E=1)
    h = _state(a, 2)
    C = torch.randn(2, 4, dtype=torch.float64)
    xa = a.predict(h, a.class_drive(C))[1]
    xb = b.predict(h, b.class_drive(C))[1]
    assert not torch.allclose(xa, xb)
    hh = torch.tensor([-2.0, 0.5], dtype=torch.float64)
    torch.testing.assert_close(b.f(hh), torch.tensor([-0.02, 0.5], dtype=torch.float64))
    torch.testing.assert_close(b.df(hh), torch.tensor([0.01, 1.0], dtype=torch.float64))


def test_ensemble_members_are_independent():
    net = _net(E=3)
    C = torch.randn(2, 4, dtype=torch.float64)
    y = torch.randn(1, 2, 6, 3, dtype=torch.float64)
    pred, loss, _ = net(C, y)
    one = net.member(1).double()
    pred1, loss1, _ = one(C, y)
    torch.testing.assert_close(pred[1:2], pred1)
    torch.testing.assert_close(loss[1:2], loss1)


def test_loss_is_eq7():
    net = _net(E=1)
    C = torch.randn(2, 4, dtype=torch.float64)
    y = torch.randn(1, 2, 5, 3, dtype=torch.float64)
    _, loss, _ = net(C, y)
    h = net.zero_state(2)
    cd = net.class_drive(C)
    total = torch.zeros(1, 2, dtype=torch.float64)
    for t in range(5):
        out = net.step(h, cd, y[:, :, t])
        total += 0.5 * ((out.eps**2).sum(-1) + sum(a * (en**2).sum(-1) for a, en in zip(net.cfg.alpha, out.e)))
        h = out.h_q
    torch.testing.assert_close(loss.sum(-1), total)
