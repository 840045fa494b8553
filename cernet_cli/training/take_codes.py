"""Per-take class vectors learnt with the weights (``train(..., take_codes=True)``).

With several takes of a class, a network trained on the class's one-hot alone can only learn one
path per class (near the takes' mean); recognition by synthesis then fits one class vector per
take on the frozen network (``inference.hypotheses.fit_demo_C``) and gets only what that network
happens to offer.  Here every take i has its own class vector C_i = onehot(class_i) + d_i, learnt
by the same BPTT gradient as the weights (Adam on d, the epoch's learning rate), so the network
learns to draw each take from a vector next to its class's one-hot:

* the offsets of each class are kept centred (after every step the class's mean offset is
  subtracted), so the class's one-hot is exactly the mean of its takes' vectors: generation and
  one-hot hypotheses use it unchanged, and ``fit_demo_C`` (which starts from the one-hot) finds
  the take's vector near where it starts;
* a take alone in its class keeps its one-hot (its offset is its own mean: zero).
"""

from __future__ import annotations

import numpy as np
import torch

BETAS, EPS = (0.9, 0.999), 1e-8


class TakeCodes:
    """The (E, N, K) class vectors of N takes for an ensemble of E, with their Adam moments."""

    def __init__(self, class_index: np.ndarray, n_classes: int, members: int, dtype, device):
        idx = torch.as_tensor(np.asarray(class_index), device=device)
        self.onehot = torch.nn.functional.one_hot(idx, n_classes).to(dtype)  # (N, K)
        self.d = torch.zeros((members, *self.onehot.shape), dtype=dtype, device=device)
        self.m, self.v, self.t = torch.zeros_like(self.d), torch.zeros_like(self.d), 0
        members_of = torch.nn.functional.one_hot(idx, n_classes).to(dtype)  # (N, K) take -> class
        self._mean = members_of @ (members_of / members_of.sum(0).clamp(min=1)).T  # (N, N) class mean

    @property
    def C(self) -> torch.Tensor:
        return self.onehot + self.d

    def step(self, dC: torch.Tensor, lr: float, rows: torch.Tensor | None = None) -> None:
        """One Adam step on the offsets from dL/dC (E, N, K), then re-centre each class.
        ``rows``: dC (E, n, K) is the gradient of those takes only (a mini-batch) and only their
        offsets and moments move; the caller advances ``t`` once per epoch (every take is in
        exactly one mini-batch of an epoch, so ``t`` is each take's own step count)."""
        if rows is None:
            self.t += 1
            rows = slice(None)
        m, v = self.m[:, rows], self.v[:, rows]
        m.mul_(BETAS[0]).add_(dC, alpha=1 - BETAS[0])
        v.mul_(BETAS[1]).addcmul_(dC, dC, value=1 - BETAS[1])
        self.m[:, rows], self.v[:, rows] = m, v
        mh, vh = m / (1 - BETAS[0] ** self.t), v / (1 - BETAS[1] ** self.t)
        self.d[:, rows] -= lr * mh / (vh.sqrt() + EPS)
        self.d -= self._mean @ self.d  # (N, N) @ (E, N, K): each class's mean offset is 0

    def state(self) -> dict[str, torch.Tensor]:
        return {"codes.d": self.d, "codes.m": self.m, "codes.v": self.v, "codes.t": torch.as_tensor(self.t)}

    def restore(self, tensors: dict[str, torch.Tensor]) -> None:
        for k in ("d", "m", "v"):
            getattr(self, k).copy_(tensors[f"codes.{k}"])
        self.t = int(tensors["codes.t"])
