"""The hand-written BPTT must give exactly autograd's loss and gradients on CERNet.forward."""

import pytest
import torch

from cernet_cli.model.bptt import loss_and_grads
from cernet_cli.model.network import CERNet, ModelConfig


@pytest.mark.parametrize("activation", ["tanh", "leaky_relu"])
@pytest.mark.parametrize("feedback", [True, False])
@pytest.mark.parametrize("nodes", [[6], [7, 5, 3]])
def test_manual_bptt_matches_autograd(activation, feedback, nodes):
    torch.manual_seed(0)
    N = len(nodes)
    cfg = ModelConfig(nodes, [2.0, 3.0, 5.0][:N], [0.3, 0.2, 0.1][:N], n_classes=4, activation=activation)
    net = CERNet(cfg, ensemble=2).double()
    B, T = 3, 9
    C = torch.randn(2, B, 4, dtype=torch.float64, requires_grad=True)
    y = torch.randn(1, B, T, 3, dtype=torch.float64)

    if feedback:
        _, terms, _ = net(C, y)
    else:  # open loop, loss on eps only
        pred, _, _ = net(C, steps=T)
        terms = 0.5 * ((pred - y) ** 2).sum(-1)
    ref_loss = terms.mean(dim=(1, 2))
    ref_loss.sum().backward()

    loss, grads, dC, _ = loss_and_grads(net, C.detach(), y, feedback=feedback, want_C=True)
    torch.testing.assert_close(loss, ref_loss.detach(), rtol=1e-10, atol=1e-12)
    for name, p in net.named_parameters():
        torch.testing.assert_close(grads[name], p.grad, rtol=1e-8, atol=1e-11, msg=name)
    torch.testing.assert_close(dC, C.grad, rtol=1e-8, atol=1e-11)


@pytest.mark.parametrize("K", [1, 4, 20])
@pytest.mark.parametrize("nodes", [[6], [7, 5, 3]])
def test_truncated_bptt_matches_autograd_on_detached_chunks(K, nodes):
    """truncate=K == autograd through CERNet.forward run chunk by chunk, the state detached
    between chunks [0, K), [K, 2K), ... (K >= T is full BPTT)."""
    torch.manual_seed(1)
    N = len(nodes)
    cfg = ModelConfig(nodes, [2.0, 3.0, 5.0][:N], [0.3, 0.2, 0.1][:N], n_classes=4)
    net = CERNet(cfg, ensemble=2).double()
    B, T = 3, 9
    C = torch.randn(2, B, 4, dtype=torch.float64)
    y = torch.randn(1, B, T, 3, dtype=torch.float64)
    h, terms = None, []
    for lo in range(0, T, K):
        _, tm, h = net(C, y[:, :, lo : lo + K], h0=h)
        terms.append(tm)
        h = [s.detach() for s in h]
    ref_loss = torch.cat(terms, dim=2).mean(dim=(1, 2))
    ref_loss.sum().backward()
    loss, grads, _, _ = loss_and_grads(net, C, y, feedback=True, truncate=K)
    torch.testing.assert_close(loss, ref_loss.detach(), rtol=1e-10, atol=1e-12)
    for name, p in net.named_parameters():
        torch.testing.assert_close(grads[name], p.grad, rtol=1e-8, atol=1e-11, msg=name)
    if K < T:  # and it really differs from full BPTT
        _, full, _, _ = loss_and_grads(net, C, y, feedback=True)
        assert not torch.allclose(full["W_r.0"], grads["W_r.0"])


def test_truncate_is_checked_and_recorded(tmp_path):
    import json

    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    net = CERNet(ModelConfig([4], [2.0], [0.1], n_classes=2), ensemble=1)
    with pytest.raises(ValueError):
        loss_and_grads(net, torch.zeros(1, 1, 2), torch.zeros(1, 1, 5, 3), truncate=0)
    ds = builtin_alphabet(steps=20).select("ab")
    train(TrainConfig(preset="A", epochs=2, rule=BPTTConfig(truncate=1)), ds, out=tmp_path)
    assert json.loads((tmp_path / "run.json").read_text())["truncate"] == 1
    assert json.loads((tmp_path / "seed_00.json").read_text())["training"]["truncate"] == 1
    with pytest.raises(ValueError):
        train(TrainConfig(preset="A", epochs=1, rule=BPTTConfig(truncate=1, autograd=True)), ds)


def test_want_object_and_keywords_are_one_api():
    """``want=Want(...)`` asks for what ``want_params=`` / ``want_C=`` ask for; an unknown keyword is refused."""
    from cernet_cli.model.bptt import Want

    torch.manual_seed(0)
    net = CERNet(ModelConfig([6, 4], [2.0, 3.0], [0.3, 0.2], n_classes=3), ensemble=1).double()
    C, y = torch.randn(1, 2, 3, dtype=torch.float64), torch.randn(1, 2, 7, 3, dtype=torch.float64)
    l1, g1, dC1, _ = loss_and_grads(net, C, y, want_params=False, want_C=True)
    l2, g2, dC2, _ = loss_and_grads(net, C, y, want=Want(want_params=False, want_C=True))
    assert g1 is None and g2 is None
    torch.testing.assert_close(dC1, dC2, rtol=0, atol=0)
    torch.testing.assert_close(l1, l2, rtol=0, atol=0)
    _, g3, dC3, _ = loss_and_grads(net, C, y)  # the default: weight gradients, no dL/dC
    assert dC3 is None and set(g3) == {n for n, _ in net.named_parameters()}
    with pytest.raises(TypeError, match="want_c"):
        loss_and_grads(net, C, y, want_c=True)
