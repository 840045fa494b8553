"""The numba window kernel: one trial's past-reconstruction window (forward + BPTT for dL/dC)
in compiled code, so a live step with multi-large fits the 50 ms control period.
"""

from __future__ import annotations

import threading

import numpy as np
import torch

# --- the numba kernel: one trial's window forward + backward, no torch op overhead ------------
# At batch 1 torch is op-overhead bound (~3-7 us per op, ~60 ops per network step, ~750 network
# steps per control step with W = 50 and 15 iterations).  This kernel computes exactly what
# ``bptt.loss_and_grads(..., Want(want_params=False, want_C=True))`` computes for one trial (tanh or leaky ReLU),
# with BLAS matrix-vector products called from compiled code.  numba is optional
# (``pip install numba``); it is imported only when kernel="numba" is asked for.
_NUMBA_FN = None


def _numba_fn():
    """The compiled window kernel (model/window_numba.py), imported on first use."""
    global _NUMBA_FN
    if _NUMBA_FN is None:
        try:
            from cernet_cli.model.window_numba import window
        except ImportError as e:
            if getattr(e, "name", None) != "numba":
                raise
            raise ValueError("kernel 'numba' needs numba: pip install numba") from None
        _NUMBA_FN = window
    return _NUMBA_FN


class NumbaWindow:
    """Window loss, dL/dC and predictions per trial with the numba kernel (float32, tanh or leaky ReLU)."""

    def __init__(self, net):
        from numba.typed import List

        fn = _numba_fn()

        def per_layer(ps):  # a tuple of arrays, not a typed list: numba types it in C at each call
            return tuple(np.ascontiguousarray(p.detach()[0].cpu().numpy().astype(np.float32)) for p in ps)

        self.fn = fn
        self.W_r, self.b_r = per_layer(net.W_r), per_layer(net.b_r)
        # a single layer has no W_hh: one unused (1, 1) array keeps the tuple's type
        self.W_hh = per_layer(net.W_hh) or (np.zeros((1, 1), dtype=np.float32),)
        self.W_c = np.ascontiguousarray(net.W_c.detach()[0].cpu().numpy().astype(np.float32))
        self.W_o = np.ascontiguousarray(net.W_o.detach()[0].cpu().numpy().astype(np.float32))
        self.b_o = np.ascontiguousarray(net.b_o.detach()[0].cpu().numpy().astype(np.float32))
        self.k = np.array([float(v) for v in net.inv_tau], dtype=np.float32)
        self.al = np.array([float(v) for v in net.alpha], dtype=np.float32)
        # one argument for the kernel: a tuple of arrays and tuples of arrays, which numba's
        # dispatcher types without Python (a typed List costs ~0.2 ms per call there)
        self.weights = (self.W_r, self.b_r, self.W_hh, self.W_c, self.W_o, self.b_o, self.k, self.al)
        self.nodes = list(net.cfg.nodes)
        self.leaky = net.cfg.activation == "leaky_relu"
        self._zero = List()  # the zero start state (the kernel only reads it)
        for H in self.nodes:
            self._zero.append(np.zeros(H, dtype=np.float32))
        # compile (or load from numba's cache) now, not at the first live step: a first-call JIT
        # takes seconds, during which a person moving the arm would not be observed
        for feedback in (False, True):
            self.one(
                np.zeros(self.W_c.shape[1], np.float32),
                np.zeros((1, self.W_o.shape[0]), np.float32),
                None,
                np.ones(1, np.float32),
                feedback,
            )

    def one(self, C: np.ndarray, y: np.ndarray, h0, w: np.ndarray, feedback: bool):
        if h0 is None:
            hl = self._zero
        else:
            from numba.typed import List

            hl = List()
            for s in h0:
                hl.append(np.ascontiguousarray(s, dtype=np.float32))
        return self.fn(
            self.weights,
            np.ascontiguousarray(C, dtype=np.float32),
            np.ascontiguousarray(y, dtype=np.float32),
            hl,
            np.ascontiguousarray(w, dtype=np.float32),
            bool(feedback),
            self.leaky,
        )

    def batch(self, C: torch.Tensor, y: torch.Tensor, h0, w: torch.Tensor, feedback: bool):
        """C (B, K), y (B, L, D), h0 per layer (B, H) or None -> loss (B,), dC (B, K), pred (B, L, D)."""
        Cn, yn, wn = C.cpu().numpy(), y.cpu().numpy(), w.cpu().numpy()
        hn = None if h0 is None else [s.cpu().numpy() for s in h0]
        losses, dCs, preds = [], [], []
        for b in range(Cn.shape[0]):
            l, dC, X = self.one(Cn[b], yn[b], None if hn is None else [s[b] for s in hn], wn, feedback)
            losses.append(l)
            dCs.append(dC)
            preds.append(X)
        dev, dt = C.device, C.dtype
        return (
            torch.tensor(losses, dtype=dt, device=dev),
            torch.as_tensor(np.stack(dCs)).to(dev, dt),
            torch.as_tensor(np.stack(preds)).to(dev, dt),
        )


# --- the numba training kernel: loss_and_grads for a whole ensemble in one call -----------------
def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


_THREADS = {"members": 1}


def set_member_threads(n: int) -> None:
    """How many threads the training kernel runs an ensemble's members on (the run's thread count,
    training.loop.RunData.load)."""
    _THREADS["members"] = max(1, int(n))


def _one_blas_thread() -> None:
    """Every BLAS library in the process (the one the kernel's products call: scipy's OpenBLAS,
    loaded here first) held at one thread a call, once: the kernel's results then do not depend on
    how many threads BLAS would have taken (a run in another process came out different in the last
    bits), and two members each asking OpenBLAS for two threads ran slower than one member (F, 10
    seeds: 1.31x the time of torch on one thread, against 0.44x with BLAS at one)."""
    if not _THREADS.get("blas_limited"):
        import scipy.linalg.cython_blas  # noqa: F401 -- the library numba's products call, loaded before it is limited
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1, user_api="blas")
        _THREADS["blas_limited"] = True


def member_threads() -> int:
    return _THREADS["members"]


def _layers(ps, E: int) -> tuple:
    # per-layer (E, ...) float32 arrays sharing the tensors' memory; an empty list (a single layer's
    # W_hh) becomes one unused (E, 1, 1) array, which keeps the tuple's type
    arrs = tuple(p.detach().numpy() for p in ps)
    return arrs or (np.zeros((E, 1, 1), dtype=np.float32),)


def leaky(net) -> bool:
    return net.cfg.activation == "leaky_relu"


def _weights(net, rates) -> tuple:
    """The kernels' weights argument: per-layer tuples of (E, ...) arrays sharing the tensors'
    memory, then W_c, W_o, b_o, 1/tau and the posterior rates."""
    E = net.E
    return (
        _layers(net.W_r, E),
        _layers(net.b_r, E),
        _layers(net.W_hh, E),
        net.W_c.detach().numpy(),
        net.W_o.detach().numpy(),
        net.b_o.detach().numpy(),
        net.inv_tau.numpy().astype(np.float32),
        np.asarray(rates, dtype=np.float32),
    )


_WORKSPACES: dict = {}


def workspace(slot: tuple, nodes: list[int], B: int, T: int, D: int) -> tuple:
    """The kernels' buffers for a pass of B takes x T steps (bptt_numba.member's ``ws``), one set per
    thread slot (the calling thread and the slot of a member thread it started), kept for the next
    epoch (the same shapes every epoch)."""
    key = (tuple(nodes), B, T, D)
    ws = _WORKSPACES.get(slot)
    if ws is None or ws[0] != key:

        def layers():
            return tuple(np.empty((T, B, h), dtype=np.float32) for h in nodes)

        bufs = (layers(), layers(), layers(), layers(), np.empty((T, B, D), np.float32), layers(), layers())
        ws = _WORKSPACES[slot] = (key, bufs + (np.empty((T, B, D), np.float32),))
    return ws[1]


def _on_threads(fn, E: int) -> None:
    """fn(e, slot) for every member e: the members split over ``member_threads()`` threads (this one
    and daemon threads started for the call, so none outlives it or holds up the process's exit),
    each with its thread slot for ``workspace``; or one after the other here."""
    n, caller = min(member_threads(), E), threading.get_ident()
    if n <= 1:
        for e in range(E):
            fn(e, (caller, 0))
        return
    errors: list[BaseException] = []

    def run(slot: int) -> None:
        try:
            for e in range(slot, E, n):
                fn(e, (caller, slot))
        except BaseException as exc:  # noqa: BLE001 -- raised again in the calling thread
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(slot,), daemon=True) for slot in range(1, n)]
    for t in threads:
        t.start()
    run(0)
    for t in threads:
        t.join()
    if errors:
        raise errors[0]


def _empty_like(weights: tuple) -> tuple:
    return tuple(tuple(np.empty_like(a) for a in layer) for layer in weights[:3]) + tuple(np.empty_like(a) for a in weights[3:6])


def _named(net, grads: tuple) -> dict:
    """{parameter name: tensor} of the kernels' gradient (or delta) tuple."""
    g_r, g_br, g_hh, g_c, g_o, g_bo = grads
    named = {f"W_r.{n}": g_r[n] for n in range(net.n_layers)}
    named.update({f"b_r.{n}": g_br[n] for n in range(net.n_layers)})
    named.update({f"W_hh.{n}": g_hh[n] for n in range(net.n_layers - 1)})
    named.update({"W_c": g_c, "W_o": g_o, "b_o": g_bo})
    return {k: torch.from_numpy(v) for k, v in named.items()}


def _inputs(net, C: torch.Tensor, y: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """C (E, B, K) and y time-major (E or 1, T, B, D): a step's rows together."""
    E, B = net.E, C.shape[1]
    Cn = np.ascontiguousarray(C.detach().expand(E, B, C.shape[2]).numpy())
    return Cn, np.ascontiguousarray(y.detach().numpy().transpose(0, 2, 1, 3))


def numba_loss_and_grads(net, C: torch.Tensor, y: torch.Tensor, want, weight=None):
    """``bptt.loss_and_grads`` (zero start state, float32, CPU) by the compiled ensemble kernel
    (model/bptt_numba.py): the same ``want`` (a ``bptt.Want``: feedback, truncation, which
    gradients) and ``weight``, the same (loss (E,), {name: grad} or None, dL/dC or None, predictions)."""
    from cernet_cli.model.bptt_numba import member

    _one_blas_thread()
    E, B, T, D = net.E, C.shape[1], y.shape[2], y.shape[3]
    weight = 1.0 / (B * T) if weight is None else weight  # the mean over steps and takes
    w = weight.detach().numpy() if torch.is_tensor(weight) else np.full(T, float(weight), np.float32)
    w = np.ascontiguousarray(w, dtype=np.float32)
    weights = _weights(net, net.alpha.numpy())
    Cn, yn = _inputs(net, C, y)
    out = (np.empty(E, np.float64), np.empty((E, B, T, D), np.float32), np.zeros((E, B, C.shape[2]), np.float32))
    grads = _empty_like(weights)
    flags = (want.feedback, leaky(net), int(want.truncate or 0), want.want_params, want.want_C, -1.0)
    nodes = list(net.cfg.nodes)
    _on_threads(lambda e, slot: member(e, weights, (Cn, yn, w), flags, out, grads, workspace(slot, nodes, B, T, D)), E)
    loss = torch.from_numpy(out[0]).to(torch.float32)
    pred = torch.from_numpy(out[1])
    dC = torch.from_numpy(out[2]) if want.want_C else None
    return loss, (_named(net, grads) if want.want_params else None), dC, pred


def numba_local_pass(net, C: torch.Tensor, y: torch.Tensor, alpha_x: float, alpha_h: float, clamp, learn_upper: bool, mean: bool):
    """``training.rules.release.local_pass`` by the compiled kernel (model/bptt_numba.py
    ``release_member``): (released loss (E,), Eq. 7 loss (E,), {name: delta}, predictions)."""
    from cernet_cli.model.bptt_numba import release_member

    _one_blas_thread()
    E, B, T, D = net.E, C.shape[1], y.shape[2], y.shape[3]
    weights = _weights(net, [float(alpha_x)] + [float(alpha_h)] * (net.n_layers - 1))
    Cn, yn = _inputs(net, C, y)
    out = (np.empty(E, np.float64), np.empty(E, np.float64), np.empty((E, B, T, D), np.float32))
    deltas = _empty_like(weights)
    flags = (leaky(net), -1.0 if clamp is None else float(clamp), bool(learn_upper), bool(mean))
    nodes = list(net.cfg.nodes)
    _on_threads(lambda e, slot: release_member(e, weights, Cn, yn, flags, out, deltas, workspace(slot, nodes, B, T, D)), E)
    f32 = torch.float32
    return torch.from_numpy(out[0]).to(f32), torch.from_numpy(out[1]).to(f32), _named(net, deltas), torch.from_numpy(out[2])


def prepare_training_kernel(n_layers: int, rule: str = "bptt") -> None:
    """Compile the training kernel of ``rule`` ("bptt" | "reference", the release rule's stored
    name) for networks of ``n_layers`` layers, or load it from numba's on-disk cache (a second; the
    first time on a machine, tens of seconds): a tiny network's pass, so that the caller can show
    that wait instead of a silent first epoch."""
    from cernet_cli.model.bptt import Want
    from cernet_cli.model.network import CERNet, ModelConfig

    cfg = ModelConfig([2] * n_layers, [2.0] * n_layers, [0.1] * n_layers, n_classes=2)
    net, C, y = CERNet(cfg, 1), torch.eye(2).unsqueeze(0), torch.zeros(1, 2, 3, 3)
    if rule == "bptt":
        numba_loss_and_grads(net, C, y, Want(True, True))
    else:
        numba_local_pass(net, C, y, 0.01, 0.05, 2.0, False, False)
