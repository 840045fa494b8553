"""The memory-fidelity ratio (metrics/fidelity.py) against a hand computation, and on a model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cernet_cli.metrics.fidelity import AGAINST_CLASS, AGAINST_OTHERS, fidelity_ratio, nearest_other_take

T = 9  # constant paths of T steps: the DTW of two constants a, b is sqrt(T) |a - b| on every axis


def const(*values):
    return np.stack([np.full((T, 3), v, dtype=float) for v in values])


def test_hand_computed_ratio_with_several_takes_per_class():
    # class a: takes at 0, 1, 3; class b: takes at 10, 14.  Nearest other take of its class:
    # 0 -> 1 (1), 1 -> 0 (1), 3 -> 1 (2), 10 -> 14 (4), 14 -> 10 (4): median 2.
    demos, labels = const(0, 1, 3, 10, 14), list("aaabb")
    # regenerations off by 0.5, 0, 0.5, 1, 3: median 0.5
    regen = const(0.5, 1, 2.5, 11, 11)
    r = fidelity_ratio(regen, demos, labels)
    s = math.sqrt(T)
    assert r["spread"] == pytest.approx([1 * s, 1 * s, 2 * s, 4 * s, 4 * s])
    assert r["regeneration"] == pytest.approx([0.5 * s, 0, 0.5 * s, 1 * s, 3 * s])
    assert r["spread_median"] == pytest.approx(2 * s)
    assert r["regeneration_median"] == pytest.approx(0.5 * s)
    assert r["ratio"] == pytest.approx(0.25)
    assert r["against"] == AGAINST_CLASS and r["alone_in_class"] == 0 and r["takes"] == 5
    # the yardstick: each class's mean take (a: 4/3, b: 12) is 4/3, 1/3, 5/3, 2, 2 from the takes: median 5/3
    assert r["ratio_class_mean"] == pytest.approx((5 / 3) / 2)


def test_one_take_per_class_is_measured_against_the_other_classes_and_says_so():
    # a 0, b 1, c 5: nearest take of another class 1, 1, 4 -> median 1; regenerations off by 0.2, 0.4, 0.6
    demos, labels = const(0, 1, 5), list("abc")
    r = fidelity_ratio(const(0.2, 1.4, 5.6), demos, labels)
    assert r["ratio"] == pytest.approx(0.4)
    assert r["against"] == AGAINST_OTHERS and r["alone_in_class"] == 3
    assert r["ratio_class_mean"] is None  # a class's mean of one take is the take itself: no yardstick


def test_mixed_classes_count_the_takes_alone_in_their_class():
    d, own = nearest_other_take(const(0, 1, 3), list("aab"))
    assert d == pytest.approx(np.array([1, 1, 2]) * math.sqrt(T))  # b (alone) -> a's take at 1
    assert own.tolist() == [True, True, False]
    r = fidelity_ratio(const(0, 1, 3), const(0, 1, 3), list("aab"))
    assert r["ratio"] == 0.0 and "1 alone in their class" in r["against"]
    assert r["ratio_class_mean"] is None


def test_a_time_shifted_regeneration_costs_what_dtw_says():
    # DTW tolerates timing: a step shifted by one sample stays closer than a constant 0.5 off
    t = np.arange(T)
    step = np.stack([np.where(t >= 4, 1.0, 0.0)] * 3, -1)
    shifted = np.stack([np.where(t >= 5, 1.0, 0.0)] * 3, -1)
    demos = np.stack([step, step + 2.0])
    r = fidelity_ratio(np.stack([shifted, step + 2.0]), demos, list("aa"))
    assert r["regeneration"] == pytest.approx([0.0, 0.0])
    assert r["spread"] == pytest.approx([2 * math.sqrt(T)] * 2)


def test_mismatched_inputs_are_errors():
    with pytest.raises(ValueError, match="regenerations"):
        fidelity_ratio(const(0), const(0, 1), list("ab"))
    with pytest.raises(ValueError, match="two takes"):
        nearest_other_take(const(0), ["a"])


def test_model_fidelity_of_a_trained_model(tmp_path):
    """On a real (briefly trained) model: per-take class vectors with several takes a class, the
    one-hot with one; the ratio is the ratio of the two medians."""
    from helpers import toy_dataset

    from cernet_cli.data.dataset import Dataset
    from cernet_cli.experiments.fidelity import describe, model_fidelity
    from cernet_cli.model.memory import load_model
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    ds = toy_dataset(3, 30)
    two = Dataset(np.concatenate([ds.trajectories, ds.trajectories * 1.05]), ds.labels * 2, ds.dt, dict(ds.metadata))
    train(TrainConfig(preset="A", epochs=30, save_every=None, rule=BPTTConfig(lr=1e-2)), two, out=tmp_path / "m")
    mem = load_model(tmp_path / "m")
    f = model_fidelity(mem, two, iters=5)
    assert f["takes"] == 6 and f["against"] == AGAINST_CLASS and "per take" in f["class_vectors"]
    assert f["ratio"] == pytest.approx(f["regeneration_median"] / f["spread_median"])
    assert np.isfinite(f["ratio_onehot"])
    one = model_fidelity(mem, ds)
    assert one["against"] == AGAINST_OTHERS and one["class_vectors"] == "one-hot per class"
    assert "memory fidelity" in describe(f) and "each class's mean take would score" in describe(f)
    assert f["ratio_class_mean"] == pytest.approx(
        fidelity_ratio(two.trajectories, two.trajectories, two.labels)["ratio_class_mean"]
    )
    assert "mean take" not in describe(one)
