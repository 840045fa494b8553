"""Calibration metrics and early decisions against values computed by hand on small inputs."""

from __future__ import annotations

import numpy as np
import pytest

from cernet_cli.metrics import calibration as cal

CONF = np.array([0.9, 0.8, 0.7, 0.6])
CORRECT = np.array([True, False, True, False])


def test_auroc_counts_pairs():
    # pairs (correct, wrong): 0.9>0.8, 0.9>0.6, 0.7<0.8, 0.7>0.6 -> 3 of 4
    assert cal.auroc(CONF, CORRECT) == pytest.approx(0.75)
    assert cal.auroc([0.5, 0.5], [True, False]) == pytest.approx(0.5)  # a tie counts half
    assert cal.auroc(CONF, np.ones(4, bool)) is None


def test_ece_in_15_bins():
    # each confidence in its own bin: mean |acc - conf| = (0.1 + 0.8 + 0.3 + 0.6) / 4
    assert cal.ece(CONF, CORRECT) == pytest.approx(0.45)
    # two in one bin (0.80 and 0.81 -> bin 12): |0.5 - 0.805| for both
    assert cal.ece([0.80, 0.81], [True, False]) == pytest.approx(0.305)
    assert cal.ece([1.0], [True]) == pytest.approx(0.0)  # conf 1 goes in the last bin


def test_ece_consistency_by_hand():
    # one trial at 0.5: any outcome is 0.5 away, so a calibrated predictor's ECE is always 0.5
    c = cal.ece_consistency([0.5], [True])
    assert c["ece_floor"] == pytest.approx(0.5) and c["ece_floor_90"] == pytest.approx(0.5) and c["ece_p"] == 1.0
    assert cal.ece_consistency([1.0, 1.0], [True, True])["ece_floor"] == 0.0  # certain and right: no noise
    # 0.25 and 0.75 in two bins: ECE 0.25 (p 9/16), 0.5 (6/16) or 0.75 (1/16) -> median 0.25,
    # P(ECE >= 0.5) = 7/16 for the observed 0.5 (both outcomes 1: |1 - .25| + |1 - .75| over 2)
    c = cal.ece_consistency([0.25, 0.75], [True, True], draws=20000)
    assert cal.ece([0.25, 0.75], [True, True]) == pytest.approx(0.5)
    assert c["ece_floor"] == pytest.approx(0.25) and c["ece_p"] == pytest.approx(7 / 16, abs=0.015)
    assert c == cal.ece_consistency([0.25, 0.75], [True, True], draws=20000)  # seeded


def test_ece_consistency_tells_noise_from_miscalibration():
    rng = np.random.default_rng(3)
    conf = rng.uniform(0.5, 1.0, 400)
    calibrated = rng.random(400) < conf
    overconfident = rng.random(400) < conf - 0.25
    ok, bad = cal.ece_consistency(conf, calibrated), cal.ece_consistency(conf, overconfident)
    assert ok["ece_p"] > 0.05 and bad["ece_p"] < 0.01
    assert ok["ece_floor"] > 0.02  # a calibrated predictor on 400 trials does not score 0
    assert cal.ece_consistency(conf[:100], calibrated[:100])["ece_floor"] > ok["ece_floor"]  # fewer trials: more noise
    s = cal.summary(np.stack([conf, 1 - conf], axis=1), np.where(calibrated, 0, 1))
    assert s["ece_floor"] == pytest.approx(ok["ece_floor"]) and s["ece_p"] == pytest.approx(ok["ece_p"])


def test_reliability_consistency_bars():
    conf = np.r_[np.full(100, 0.5), np.full(5, 1.0)]
    correct = np.r_[np.arange(100) < 90, np.ones(5, bool)]
    rows = {r["lo"]: r for r in cal.reliability(conf, correct)["bins"] if r["n"]}
    half, one = rows[7 / 15], rows[14 / 15]
    assert half["n"] == 100 and half["accuracy"] == pytest.approx(0.9)
    # 100 fair coins: 90 % of their means within 0.5 +- 1.645 x 0.05
    assert half["calibrated_lo"] == pytest.approx(0.42, abs=0.015) and half["calibrated_hi"] == pytest.approx(0.58, abs=0.015)
    assert not half["calibrated_lo"] <= half["accuracy"] <= half["calibrated_hi"]  # 0.9 right at 0.5: miscalibrated
    assert one["calibrated_lo"] == one["calibrated_hi"] == 1.0  # certain: no room
    assert all(r["calibrated_lo"] is None for r in cal.reliability(conf, correct)["bins"] if not r["n"])


def test_reliability_figure(tmp_path):
    from cernet_cli.report.recognition_figures import captions, plot_reliability

    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(3) * 0.5, size=(60, 20))  # (trials, steps, classes)
    truth = rng.integers(0, 3, 60)
    f = plot_reliability(p, truth, tmp_path / "reliability.png")
    assert f.read_bytes()[:4] == b"\x89PNG" and f.stat().st_size > 5000
    assert "calibrated" in captions({}, 60, "synthesis")["reliability"]


def test_brier_multiclass():
    p = np.array([[0.9, 0.1], [0.2, 0.8]])
    assert cal.brier(p, [0, 0]) == pytest.approx((0.01 + 0.01 + 0.64 + 0.64) / 2)


def test_risk_coverage_aurc_and_selective_accuracy():
    cov, risk = cal.risk_coverage(CONF, CORRECT)
    assert np.allclose(cov, [0.25, 0.5, 0.75, 1.0])
    assert np.allclose(risk, [0.0, 0.5, 1 / 3, 0.5])
    assert cal.aurc(CONF, CORRECT) == pytest.approx((0 + 0.5 + 1 / 3 + 0.5) / 4)
    assert cal.selective_accuracy(CONF, CORRECT, 0.5) == pytest.approx(0.5)
    assert cal.selective_accuracy(CONF, CORRECT, 0.25) == pytest.approx(1.0)


def test_summary_and_by_fraction_agree():
    p = np.array([[0.9, 0.1], [0.2, 0.8], [0.7, 0.3], [0.4, 0.6]])
    y = np.array([0, 0, 0, 0])
    s = cal.summary(p, y)
    conf, correct = cal.top_confidence(p, y)
    assert s["accuracy"] == pytest.approx(0.5) and s["auroc"] == cal.auroc(conf, correct)
    hist = np.stack([p, p], axis=1)  # (N, T=2, K)
    rows = cal.by_fraction(hist, y, fractions=(0.5, 1.0))
    assert [r["step"] for r in rows] == [1, 2] and rows[1]["ece"] == pytest.approx(s["ece"])


def test_early_decisions_by_hand():
    # trial 0 reaches 0.9 at step 2 (correct), trial 1 never does (decided at the last step, wrong)
    p = np.array([[[0.6, 0.4], [0.95, 0.05], [0.99, 0.01], [0.99, 0.01]], [[0.5, 0.5], [0.4, 0.6], [0.3, 0.7], [0.2, 0.8]]])
    e = cal.early_decisions(p, [0, 0], 0.9)
    assert e["step"] == [1, 3] and e["pred"] == [0, 1]
    assert e["accuracy"] == pytest.approx(0.5)
    assert e["earliness"] == pytest.approx((2 / 4 + 4 / 4) / 2)
    acc, earl = 0.5, 0.75
    assert e["harmonic_mean"] == pytest.approx(2 * acc * (1 - earl) / (acc + 1 - earl))
    assert e["decided_before_end"] == pytest.approx(0.5)
