"""The compiled training kernel (model/bptt_numba.py) must give the torch path's loss, gradients,
dL/dC and predictions (model/bptt.py, itself checked against autograd in tests/test_bptt.py)."""

import numpy as np
import pytest
import torch

from cernet_cli.model.bptt import Want, loss_and_grads
from cernet_cli.model.network import CERNet, ModelConfig

pytest.importorskip("numba")

from cernet_cli.model.bptt_numba import tanh  # noqa: E402
from cernet_cli.model.kernels import numba_loss_and_grads  # noqa: E402
from cernet_cli.training.config import BPTTConfig, ReleaseConfig, TrainConfig, from_options  # noqa: E402
from cernet_cli.training.rules.bptt import prefix_weights  # noqa: E402


def test_the_kernels_tanh_is_tanh_to_float_precision():
    x = np.linspace(-20, 20, 400_001).astype(np.float32)
    got = np.array([tanh(v) for v in x[::97]], dtype=np.float64)
    assert np.abs(got - np.tanh(x[::97].astype(np.float64))).max() < 3e-7
    assert tanh(np.float32(0.0)) == 0.0 and tanh(np.float32(30.0)) <= 1.0


def _rel(a, b):
    return float((a - b).abs().max() / (b.abs().max() + 1e-12))


@pytest.mark.parametrize("nodes", [[7], [9, 5, 4]])
@pytest.mark.parametrize("activation", ["tanh", "leaky_relu"])
@pytest.mark.parametrize("feedback", [True, False])
@pytest.mark.parametrize("truncate", [None, 3])
@pytest.mark.parametrize("threads", [1, 2])
def test_numba_kernel_matches_the_torch_path(nodes, activation, feedback, truncate, threads):
    torch.manual_seed(len(nodes) + 3 * feedback)
    cfg = ModelConfig(
        nodes, [2.0 + n for n in range(len(nodes))], [0.3, 0.05, 0.01][: len(nodes)], n_classes=4, activation=activation
    )
    E, B, T = 3, 5, 11
    net = CERNet(cfg, E)
    C = torch.randn(E, B, 4)
    y = torch.rand(E, B, T, 3) - 0.5
    w = prefix_weights(T, B, 0.5)  # per-step weights, not the plain mean
    from cernet_cli.model import kernels

    kernels.set_member_threads(threads)  # the members on 1 or 2 threads
    try:
        l1, g1, d1, p1 = numba_loss_and_grads(net, C, y, Want(True, True, feedback, truncate), w)
    finally:
        kernels.set_member_threads(1)
    l0, g0, d0, p0 = loss_and_grads(net, C, y, Want(want_C=True, feedback=feedback, truncate=truncate), weight=w)
    assert _rel(l1, l0) < 1e-5
    assert _rel(p1, p0) < 1e-5
    assert _rel(d1, d0) < 1e-4
    assert set(g1) == set(g0)
    for k in g0:
        assert g1[k].shape == g0[k].shape, k
        assert _rel(g1[k], g0[k]) < 1e-4, k


def test_one_observation_set_for_every_member_and_the_mean_weight():
    torch.manual_seed(0)
    net = CERNet(ModelConfig([6], [3.0], [0.1], n_classes=3), 2)
    C, y = torch.eye(3).expand(2, 3, 3), torch.rand(1, 3, 8, 3)
    l1, g1, d1, _ = numba_loss_and_grads(net, C, y, Want(True, False))
    l0, g0, _, _ = loss_and_grads(net, C, y)
    assert d1 is None and _rel(l1, l0) < 1e-5
    assert all(_rel(g1[k], g0[k]) < 1e-4 for k in g0)


def test_training_by_either_kernel_gives_the_same_run(tmp_path):
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    ds = load_dataset("builtin").select(list("abc"))
    runs = {
        k: train(TrainConfig(preset="D", seeds=2, epochs=4, kernel=k, threads=1, rule=BPTTConfig(lr=1e-2)), ds)
        for k in ("numba", "torch")
    }
    a, b = (np.array(runs[k].history, dtype=np.float64) for k in ("numba", "torch"))
    assert a.shape == b.shape == (4, 2)
    assert np.allclose(a, b, rtol=1e-4)
    assert a[-1].max() < a[0].min()  # it learns


def test_the_kernel_is_chosen_from_the_run(tmp_path):
    from cernet_cli.training.config import BPTTConfig, ConfigError, TrainConfig
    from cernet_cli.training.parts import gradient_kernel

    assert gradient_kernel(TrainConfig(device="cpu")) == "numba"
    assert gradient_kernel(TrainConfig(device="cpu", dtype="float64")) == "torch"
    assert gradient_kernel(TrainConfig(device="cpu", kernel="torch")) == "torch"
    assert gradient_kernel(TrainConfig(device="cpu", rule=BPTTConfig(autograd=True))) == "autograd"
    with pytest.raises(ConfigError, match="float32 on the CPU"):
        gradient_kernel(TrainConfig(device="cpu", dtype="float64", kernel="numba"))


def test_mini_batches_with_take_codes_by_either_kernel_give_the_same_run():
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.training.loop import train

    ds = load_dataset("builtin").select(list("ab"))
    kw = dict(seeds=2, epochs=3, lr=1e-2, take_codes=True, batch=1, threads=1, prefix_loss=True)
    a, b = (np.array(train(from_options(preset="A", kernel=k, **kw), ds).history, dtype=np.float64) for k in ("numba", "torch"))
    assert np.allclose(a, b, rtol=1e-4)


@pytest.mark.parametrize("nodes", [[7], [9, 5, 4]])
@pytest.mark.parametrize("activation", ["leaky_relu", "tanh"])
@pytest.mark.parametrize("clamp,learn_upper,mean", [(2.0, False, False), (None, True, True), (0.05, False, True)])
def test_numba_release_pass_matches_local_pass(nodes, activation, clamp, learn_upper, mean):
    """The release rule's pass (training/rules/release.py local_pass): losses, predictions, every delta."""
    from cernet_cli.model.kernels import numba_local_pass
    from cernet_cli.training.rules.release import local_pass

    torch.manual_seed(len(nodes))
    cfg = ModelConfig(
        nodes, [2.0 + n for n in range(len(nodes))], [0.3, 0.05, 0.01][: len(nodes)], n_classes=4, activation=activation
    )
    net = CERNet(cfg, 3)
    C, y = torch.eye(4)[:3].expand(3, 3, 4), torch.rand(1, 3, 9, 3) - 0.5
    released, loss, deltas, pred = numba_local_pass(net, C, y, 0.2, 0.05, clamp, learn_upper, mean)
    ref = local_pass(net, C, y, 0.2, 0.05, clamp, learn_upper, mean)
    assert _rel(released, ref.loss_released) < 1e-5 and _rel(loss, ref.loss) < 1e-5 and _rel(pred, ref.pred) < 1e-5
    assert set(deltas) == set(ref.deltas)
    top = max(float(v.abs().max()) for v in ref.deltas.values())  # a small delta (W_c) sums terms that cancel in float32
    for k, v in ref.deltas.items():
        assert deltas[k].shape == v.shape, k
        torch.testing.assert_close(deltas[k], v, rtol=1e-4, atol=1e-6 * top, msg=k)


def test_the_release_rule_by_either_kernel_gives_the_same_run():
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    ds = load_dataset("builtin").select(list("abc"))
    a, b = (
        np.array(train(TrainConfig(preset="D", seeds=2, epochs=4, kernel=k, threads=1, rule=ReleaseConfig()), ds).history)
        for k in ("numba", "torch")
    )
    assert a.shape == (4, 2) and np.allclose(a, b, rtol=1e-4)


def test_an_almost_idle_core_counts_as_free_and_several_seeds_ask_for_it(monkeypatch):
    """The thread policy (cernet_cli.compute): 1.8 free cores (an idle machine's own background
    work) is two, 1.6 is one; with the compiled kernel several seeds of any size ask for them."""
    from cernet_cli import compute
    from cernet_cli.training.parts import run_work

    monkeypatch.delenv("CERNET_THREADS", raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(compute, "cpu_count", lambda: 2)
    for free, want in ((1.8, 2), (1.6, 1), (2.0, 2), (0.9, 1)):
        monkeypatch.setattr(compute, "free_cores", lambda free=free: free)
        assert compute.choose_threads(compute.LARGE_WORK)[0] == want, free
    small = run_work(TrainConfig(device="cpu", preset="A", seeds=10), [50], 26)
    assert small >= compute.LARGE_WORK  # 50 units x 26 x 10 = 13,000, below it for torch's ops
    assert run_work(TrainConfig(device="cpu", preset="A", seeds=10, kernel="torch"), [50], 26) == 13_000
    assert run_work(TrainConfig(device="cpu", preset="A", seeds=1), [50], 26) == 1_300  # one seed: nothing to share


def test_cernet_train_on_two_threads_ends(tmp_path):
    """The members' threads never outlive an epoch: `cernet train` on two threads exits (a pool of
    worker threads kept it waiting for them at exit, for ever)."""
    import subprocess
    import sys

    cmd = [sys.executable, "-c", "from cernet_cli.cli import main; main()", "train", "--preset", "A", "--seeds", "2"]
    cmd += ["--epochs", "2", "--threads", "2", "--no-calibrate", "--out", str(tmp_path / "run")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "run" / "run.json").exists()
