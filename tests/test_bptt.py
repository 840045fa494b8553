"""The hand-written BPTT must give exactly autograd's loss and gradients on CERNet.forward."""

import pytest
import torch

from cernet_cli.bptt import loss_and_grads
from cernet_cli.model import CERNet, ModelConfig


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
    else:   # open loop, loss on eps only
        pred, _, _ = net(C, steps=T)
        terms = 0.5 * ((pred - y) ** 2).sum(-1)
    ref_loss = terms.mean(dim=(1, 2))
    ref_loss.sum().backward()

    loss, grads, dC, _ = loss_and_grads(net, C.detach(), y, feedback=feedback, want_C=True)
    torch.testing.assert_close(loss, ref_loss.detach(), rtol=1e-10, atol=1e-12)
    for name, p in net.named_parameters():
        torch.testing.assert_close(grads[name], p.grad, rtol=1e-8, atol=1e-11, msg=name)
    torch.testing.assert_close(dC, C.grad, rtol=1e-8, atol=1e-11)
