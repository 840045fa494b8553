"""The temperature of recognition by synthesis as a curve over the observed steps (issue 23):
the curve's interpolation, its fit where the right temperature grows with the prefix (which a flat
temperature cannot follow), the stored formats, and the settings dataclass of ``calibrate``."""

from __future__ import annotations

import numpy as np
import pytest

from cernet_cli.inference import calibration as Cal
from cernet_cli.inference import temperature as Temp

STEPS = (10, 20, 40, 70, 100)


def true_tau(n):
    return 0.3 * (np.asarray(n, dtype=float) / 10) ** 0.9  # 0.3 at step 10 .. 2.4 at step 100


def growing_temperature_costs(N: int = 3000, K: int = 4, seed: int = 0):
    """costs (N, S, K) at STEPS and truth (N,) with p(truth | costs at step n) = softmax(-c / true_tau(n)):
    at each step the class is drawn from that softmax, then the columns are swapped so that the
    drawn class is the trial's one truth (the costs are exchangeable over classes, so the swap
    keeps the law of the truth given the costs)."""
    rng = np.random.default_rng(seed)
    truth = rng.integers(0, K, N)
    costs = rng.uniform(0, 3, size=(N, len(STEPS), K)) * np.asarray(STEPS, dtype=float)[None, :, None] / 10
    for s, n in enumerate(STEPS):
        p = Temp.probabilities(costs[:, s], true_tau(n))
        drawn = (p.cumsum(-1) > rng.uniform(size=(N, 1))).argmax(-1)
        rows = np.arange(N)
        a, b = costs[rows, s, drawn].copy(), costs[rows, s, truth].copy()
        costs[rows, s, truth], costs[rows, s, drawn] = a, b
    return costs, truth


@pytest.mark.parametrize("kind", ["grid", "power"])
def test_curve_fit_follows_a_temperature_that_grows_with_the_prefix(kind):
    costs, truth = growing_temperature_costs()
    curve = Temp.fit_temperature_curve(costs, truth, STEPS, kind)
    assert np.allclose(curve.at(STEPS), true_tau(STEPS), rtol=0.15)
    flat = Temp.fit_temperature_curve(costs, truth, STEPS, "flat")  # one temperature cannot
    assert flat.is_flat and not np.allclose(flat.at(STEPS), true_tau(STEPS), rtol=0.15)

    def nll(c, s):
        p = Temp.probabilities(costs[:, s], c.at(STEPS[s]))
        return -np.log(p[np.arange(len(truth)), truth]).mean()

    # the curve is at least as likely as the flat one at every step, clearly so at the ends
    assert all(nll(curve, s) <= nll(flat, s) + 2e-3 for s in range(len(STEPS)))
    assert nll(curve, 0) < nll(flat, 0) - 0.01 and nll(curve, len(STEPS) - 1) < nll(flat, len(STEPS) - 1) - 0.01


def test_curve_interpolates_in_log_log_and_clamps():
    c = Temp.TemperatureCurve((10, 100), (1.0, 10.0))  # a power law n^1 between the points
    assert c.at(31.6227766) == pytest.approx(3.16227766, rel=1e-6)
    assert c.at(1) == 1.0 and c.at(1000) == 10.0  # clamped outside the grid
    assert np.allclose(c.per_step(200)[[0, 9, 99, 199]], [1.0, 1.0, 10.0, 10.0])
    assert not c.is_flat and Temp.TemperatureCurve.flat(2.0).at(57) == 2.0
    back = Temp.TemperatureCurve.from_json(c.to_json(100))
    assert back == c and c.to_json(100)["fraction"] == [0.1, 1.0]
    assert c.describe(100) == "1 at 10% observed rising to 10 at 100% observed"
    for bad in (((10, 5), (1.0, 2.0)), ((10,), (0.0,)), ((0.5,), (1.0,)), ((10, 20), (1.0,))):
        with pytest.raises(ValueError):
            Temp.TemperatureCurve(*bad)


def test_the_old_format_reads_as_a_flat_curve():
    old = {"format": "cernet-recognition/1", "temperature": 0.7, "demo_C": [[1.0, 0.0]], "demo_labels": ["a"], "fitted_with": {}}
    cal = Cal.Calibration.from_json(old)
    assert cal.curve is None and cal.temperature_curve.is_flat and cal.temperature_curve.at(42) == 0.7
    assert "temperature_fit" not in cal.fitted_with  # find_calibration refits it when it finds the data
    new = Cal.Calibration(2.0, curve=Temp.TemperatureCurve((10, 100), (1.0, 2.0)), steps=100)
    d = new.to_json()
    assert d["format"] == Cal.CALIBRATION_FORMAT and d["temperature_curve"]["fraction"] == [0.1, 1.0]
    back = Cal.Calibration.from_json(d)
    assert back.curve == new.curve and back.steps == 100 and back.temperature == 2.0
    with pytest.raises(ValueError, match="format"):
        Cal.Calibration.from_json({**old, "format": "cernet-recognition/0"})


def test_temperature_curve_of_a_config_and_a_calibration():
    from cernet_cli.inference.config import InferConfig

    cal = Cal.Calibration(2.0, curve=Temp.TemperatureCurve((10, 100), (1.0, 2.0)), steps=100)
    assert Temp.temperature_curve(InferConfig(), cal) == cal.curve
    assert Temp.temperature_curve(InferConfig(temperature=0.5), cal) == Temp.TemperatureCurve.flat(0.5)  # --temperature: flat
    assert Temp.temperature_curve(InferConfig(), None) == Temp.TemperatureCurve.flat(1.0)  # uncalibrated
    t, js = Temp.temperature_report(cal.curve, cal)
    assert t == 2.0 and js["steps"] == [10, 100] and Temp.describe_temperature(js) == cal.curve.describe(100)


def test_calibration_fit_settings():
    f = Cal.CalibrationFit()
    assert (
        f.kind == "power"
        and f.takes == "lone"
        and f.fractions == Temp.TEMPERATURE_GRID
        and f.steps(100) == list(range(10, 101, 10))
    )
    assert Cal.CalibrationFit(fractions=(0.01, 0.5)).steps(50) == [1, 25]
    with pytest.raises(ValueError):
        Cal.CalibrationFit(kind="spline")
    with pytest.raises(ValueError):
        Cal.CalibrationFit(fractions=(0.0, 1.0))


def test_calibration_takes_augment_only_a_class_s_lone_take():
    x = np.arange(4 * 5 * 3, dtype=float).reshape(4, 5, 3) / 100
    cls = np.array([0, 0, 1, 2])  # class 0 has two takes; 1 and 2 one each
    own = np.zeros((4, 4), dtype=bool)
    own[0, 0] = own[1, 1] = True  # the takes of class 0 are scored without their own hypothesis
    takes, out, truth = Cal.CalibrationFit(level="human", copies=2).takes_and_truth(x, cls, own)
    assert len(takes) == 2 + 2 * 2 and np.array_equal(truth, [0, 0, 1, 2, 1, 2])
    assert np.array_equal(takes[:2], x[:2]) and np.array_equal(out[:2], own[:2])  # as they are, once
    assert not np.allclose(takes[2], x[2]) and not out[2:].any()  # the lone takes: augmented copies
    every = Cal.CalibrationFit(level="human", copies=2, takes="all").takes_and_truth(x, cls, own)
    assert len(every[0]) == 8 and np.array_equal(every[2], np.tile(cls, 2)) and not np.allclose(every[0][0], x[0])
