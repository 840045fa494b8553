"""The hand-written BPTT must give exactly autograd's loss and gradients on CERNet.forward."""

import numpy as np
import pytest
import torch

from cernet_cli.model.bptt import Want, loss_and_grads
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

    loss, grads, dC, _ = loss_and_grads(net, C.detach(), y, Want(want_C=True, feedback=feedback))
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
    loss, grads, _, _ = loss_and_grads(net, C, y, Want(feedback=True, truncate=K))
    torch.testing.assert_close(loss, ref_loss.detach(), rtol=1e-10, atol=1e-12)
    for name, p in net.named_parameters():
        torch.testing.assert_close(grads[name], p.grad, rtol=1e-8, atol=1e-11, msg=name)
    if K < T:  # and it really differs from full BPTT
        _, full, _, _ = loss_and_grads(net, C, y, Want(feedback=True))
        assert not torch.allclose(full["W_r.0"], grads["W_r.0"])


def test_truncate_is_checked_and_recorded(tmp_path):
    import json

    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    net = CERNet(ModelConfig([4], [2.0], [0.1], n_classes=2), ensemble=1)
    with pytest.raises(ValueError):
        loss_and_grads(net, torch.zeros(1, 1, 2), torch.zeros(1, 1, 5, 3), Want(truncate=0))
    ds = builtin_alphabet(steps=20).select("ab")
    train(TrainConfig(preset="A", epochs=2, rule=BPTTConfig(truncate=1)), ds, out=tmp_path)
    assert json.loads((tmp_path / "run.json").read_text())["truncate"] == 1
    assert json.loads((tmp_path / "seed_00.json").read_text())["training"]["truncate"] == 1
    with pytest.raises(ValueError):
        train(TrainConfig(preset="A", epochs=1, rule=BPTTConfig(truncate=1, autograd=True)), ds)


def test_what_to_compute_goes_in_one_way_as_a_want():
    """``loss_and_grads(net, C, y, Want(...), h0, weight)``: what is computed (feedback, truncation,
    which gradients) is a ``Want``, never its fields as keywords nor a dict of them (TypeError)."""
    torch.manual_seed(0)
    net = CERNet(ModelConfig([6, 4], [2.0, 3.0], [0.3, 0.2], n_classes=3), ensemble=1).double()
    C, y = torch.randn(1, 2, 3, dtype=torch.float64), torch.randn(1, 2, 7, 3, dtype=torch.float64)
    _, g1, dC1, _ = loss_and_grads(net, C, y, Want(want_params=False, want_C=True))
    assert g1 is None and dC1.shape == C.shape
    _, g3, dC3, _ = loss_and_grads(net, C, y)  # the default: weight gradients, no dL/dC
    assert dC3 is None and set(g3) == {n for n, _ in net.named_parameters()}
    for keyword in ("want_params", "want_C", "feedback", "truncate"):
        with pytest.raises(TypeError, match=keyword):
            loss_and_grads(net, C, y, **{keyword: False if keyword != "truncate" else 1})
    with pytest.raises(TypeError, match="Want"):
        loss_and_grads(net, C, y, {"want_C": True})
    with pytest.raises(TypeError, match="Want"):
        loss_and_grads(net, C, y, False)  # the old positional feedback


@pytest.mark.parametrize(
    "fields, name",
    [
        ({"want_params": 0}, "want_params"),
        ({"want_C": "yes"}, "want_C"),
        ({"feedback": None}, "feedback"),
        ({"truncate": 0}, "truncate"),
        ({"truncate": 2.5}, "truncate"),
        ({"truncate": True}, "truncate"),
    ],
)
def test_a_want_is_checked_once_when_built(fields, name):
    with pytest.raises(ValueError, match=f"^Want: {name} must be") as e:
        Want(**fields)
    assert "\n" not in str(e.value)
    assert Want(truncate=np.int64(3)).truncate == 3 and type(Want(truncate=np.int64(3)).truncate) is int
