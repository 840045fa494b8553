"""The released recognition rule (the facts below): its local C step (``local_c_delta``); its
settings are ``config.release_config`` (``cernet infer --settings release``).

At every step t, 15 iterations, each regenerating the whole past [0, t] open loop from a zero
state with the current C and stepping the raw C by the *local* rule

    C <- C - (alpha_c / L) sum_{tau in [0, t]} e_h[top]_tau W_c         (L = t + 1 observed steps)

where e_h is the released posterior error of the regeneration, propagated bottom-up from the
prediction error without changing the open-loop states:

    e_h[0] = alpha_x f'(h_p[0]) * (eps W_o),   e_h[n] = alpha_h f'(h_p[n]) * (e_h[n-1] W_hh[n-1])

alpha_x = the model's alpha[0] (0.01), alpha_h = 0.05; alpha_c = 1000 for a multi-layer model,
40 for a single-layer one; C0 = 0.05 N(0, 1); Top-1/Top-2 are read from the raw C.
"""

from __future__ import annotations

import torch

from cernet_cli.inference.config import RELEASE_ALPHA_H
from cernet_cli.model.network import LEAKY_SLOPE


@torch.no_grad()
def local_c_delta(net, C: torch.Tensor, y: torch.Tensor, w: torch.Tensor, alpha_h: float = RELEASE_ALPHA_H):
    """sum_t w_t e_h[top]_t W_c over an open-loop regeneration from a zero state.

    C (B, K) the class vectors; y (B, L, D) observations from t = 0; w (L,) weight per step.
    Returns (the delta on C (B, K), the regenerated predictions (B, L, D)).
    """
    N, B, L = net.n_layers, C.shape[0], y.shape[1]
    alpha = [float(net.cfg.alpha[0])] + [float(alpha_h)] * (N - 1)
    if net.cfg.activation == "leaky_relu":

        def df(h):
            return torch.where(h > 0, h.new_tensor(1.0), h.new_tensor(LEAKY_SLOPE))
    else:

        def df(h):
            return 1.0 - torch.tanh(h) ** 2

    h = net.zero_state(B)
    c_drive = net.class_drive(C.unsqueeze(0))
    e_top = torch.zeros_like(h[-1])
    xs = []
    for t in range(L):
        h_p, x = net.predict(h, c_drive)
        eps = x - y[:, t].unsqueeze(0)
        S = torch.bmm(eps, net.W_o)
        for n in range(N):
            e = alpha[n] * df(h_p[n]) * S
            if n + 1 < N:
                S = torch.bmm(e, net.W_hh[n])
        e_top += w[t] * e
        xs.append(x)
        h = h_p  # open loop: the states keep their priors
    dC = torch.bmm(e_top, net.W_c)[0]
    return dC, torch.stack(xs, 2)[0]
