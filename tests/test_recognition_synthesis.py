"""Recognition by synthesis: costs against brute force, the offset in closed form against a
numerical minimum, the demo-C gradient against autograd, live == batch, calibration, a seeded
small recognition run, and the JSON of `cernet infer`."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cernet_cli.inference import calibration as Cal
from cernet_cli.inference import hypotheses as Hyp
from cernet_cli.inference import recognisers as Rec
from cernet_cli.inference import temperature as Temp
from cernet_cli.inference.config import InferConfig
from cernet_cli.inference.costs import batch_costs


@pytest.fixture(scope="module")
def small(paper_aco):
    """Preset D trained briefly on three of the paper's letters (data saved as its source; conftest)."""
    from cernet_cli.model.memory import load_model

    root, ds = paper_aco
    return root, load_model(root / "model"), ds


def test_retime_identity_and_features():
    G = np.random.default_rng(0).normal(size=(2, 10, 3))
    assert np.allclose(Hyp.retime(G, (1.0,), (0.0,))[0], G)
    shifted = Hyp.retime(G, (1.0,), (2.0,))[0]
    assert np.allclose(shifted[:, :8], G[:, 2:]) and np.allclose(shifted[:, 8:], G[:, -1:])
    f = Hyp.features(G, 3.0)
    assert f.shape == (2, 10, 6) and np.allclose(f[:, 0, 3:], 0) and np.allclose(f[:, 1:, 3:], 3 * np.diff(G, axis=1))


def test_running_cost_equals_brute_force(small):
    _, mem, ds = small
    cfg = InferConfig(cost="grid", time_scales=(0.9, 1.0, 1.1), time_shifts=(-2, 0, 2), velocity_weight=2.0, offset_prior=None)
    hyp = Hyp.Hypotheses.build(mem, cfg, None, mem.steps)
    y = mem.scaler.to_norm(ds.trajectories[:2].astype(np.float64))
    c = batch_costs(hyp, y)  # (B, T, K)
    f = Hyp.features(y, 2.0)
    for n in (1, 17, 100):
        d = ((f[:, None, None, :n] - hyp.bank[None, :, :, :n]) ** 2).sum((-1, -2))  # (B, S, J)
        brute = np.stack([d[:, :, hyp.cls == k].min(axis=(1, 2)) for k in range(3)], axis=1)
        assert np.allclose(c[:, n - 1], brute)


@pytest.mark.parametrize("band", [0, 3])
def test_dtw_cost_is_the_prefix_dtw(small, band):
    from dtaidistance import dtw_ndim

    _, mem, ds = small
    cfg = InferConfig(cost="dtw", band=band, velocity_weight=2.0)
    hyp = Hyp.Hypotheses.build(mem, cfg, None, mem.steps)
    y = mem.scaler.to_norm(ds.trajectories[:2].astype(np.float64)) + 0.01
    c = batch_costs(hyp, y)
    f = Hyp.features(y, 2.0)
    for n in (2, 30, 100):
        for b in range(2):
            ref = [
                dtw_ndim.distance(f[b, :n], hyp.bank[0, j, :n], window=band + 1 if band else None, use_c=True) ** 2
                for j in range(3)
            ]
            assert np.allclose(c[b, n - 1], ref, rtol=1e-6)


def _dtw_matrix(a: np.ndarray, b: np.ndarray, band: int) -> np.ndarray:
    """The accumulated squared-distance DTW matrix C (len(a)+1, len(b)+1), cells |i - j| <= band
    (0: all): C[n, m] is the DTW of a[:n] against b[:m], both ends aligned."""
    C = np.full((len(a) + 1, len(b) + 1), np.inf)
    C[0, 0] = 0.0
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            if not band or abs(i - j) <= band:
                C[i, j] = ((a[i - 1] - b[j - 1]) ** 2).sum() + min(C[i - 1, j - 1], C[i - 1, j], C[i, j - 1])
    return C


@pytest.mark.parametrize("band", [0, 3])
def test_dtw_end_window_is_the_best_prefix_end(small, band):
    """end_window e: after n steps, the DTW of the prefix against the hypothesis's first m steps,
    the best m within n +- round(e n) (by a plain DTW matrix; without a band also by dtaidistance)."""
    from dtaidistance import dtw_ndim

    _, mem, ds = small
    e = 0.1
    cfg = InferConfig(cost="dtw", band=band, velocity_weight=2.0, end_window=e)
    hyp = Hyp.Hypotheses.build(mem, cfg, None, mem.steps)
    y = mem.scaler.to_norm(ds.trajectories[:2].astype(np.float64)) + 0.01
    c = batch_costs(hyp, y)
    f = Hyp.features(y, 2.0)
    T = hyp.bank.shape[2]
    at_n = batch_costs(Hyp.Hypotheses.build(mem, InferConfig(cost="dtw", band=band, velocity_weight=2.0), None, mem.steps), y)
    for b in range(2):
        for j in range(3):
            C = _dtw_matrix(f[b], hyp.bank[0, j], band)
            for n in (2, 30, 95):
                ends = range(max(1, n - round(e * n)), min(T, n + round(e * n)) + 1)
                assert c[b, n - 1, j] == pytest.approx(min(C[n, m] for m in ends), rel=1e-9)
                if not band:
                    ref = min(dtw_ndim.distance(f[b, :n], hyp.bank[0, j, :m], use_c=True) ** 2 for m in ends)
                    assert c[b, n - 1, j] == pytest.approx(ref, rel=1e-6)
    assert (c <= at_n + 1e-12).all() and not np.allclose(c[:, 94], at_n[:, 94])  # a window only adds ends


def test_end_window_settings():
    assert InferConfig().end_window == 0.0
    for bad in (dict(end_window=1.0), dict(end_window=-0.1), dict(end_window=float("nan")), dict(end_window=0.1, cost="grid")):
        with pytest.raises(ValueError, match="end_window"):
            InferConfig(**bad)
    with pytest.raises(ValueError, match="end_window"):
        InferConfig(end_window=0.1, refine=2)
    # a calibration stored before the setting existed was fitted with the end at n
    cal = Cal.Calibration(0.1, None, None, fitted_with=Cal._settings(InferConfig(velocity_weight=3.0)))
    del cal.fitted_with["end_window"]
    assert Cal._same_settings(cal, InferConfig(velocity_weight=3.0))
    assert not Cal._same_settings(cal, InferConfig(velocity_weight=3.0, end_window=0.12))
    cal.fitted_with = Cal._settings(InferConfig(velocity_weight=3.0, end_window=0.12))
    assert Cal._same_settings(cal, InferConfig(velocity_weight=3.0, end_window=0.12))
    assert not Cal._same_settings(cal, InferConfig(velocity_weight=3.0))


def test_takes_out_of_step_and_the_end_window_hint():
    from cernet_cli.metrics.dtw import takes_out_of_step

    T = 100
    t = np.arange(T)
    a = np.stack([np.cos(2 * np.pi * t / T), np.sin(4 * np.pi * t / T), 0 * t], axis=1)
    late = a[np.clip(t - 3, 0, T - 1)]  # the same letter drawn 3 steps late
    x = np.stack([a, late, a + 0.5, a + 0.5])  # class "p": out of step by 3; class "q": in step
    r = takes_out_of_step(x, ["p", "p", "q", "q"])
    assert r["step"] == 25 and r["pairs"] == 4 and r["median"] == pytest.approx(1.5) and r["p90"] == pytest.approx(3.0)
    assert takes_out_of_step(x[:2], ["p", "p"])["median_of_n"] == pytest.approx(3 / 25)
    assert takes_out_of_step(x[[0, 2]], ["p", "q"]) is None  # one take a class: nothing to compare
    cal = Cal.Calibration(0.1, None, None, fitted_with={"takes_out_of_step": takes_out_of_step(x[:2], ["p", "p"])})
    hint = Cal.end_window_hint(cal, InferConfig())
    assert "out of step by a median 3 steps at 25%" in hint and "--end-window 0.12" in hint
    assert Cal.end_window_hint(cal, InferConfig(end_window=0.1)) is None  # a window is set
    cal.fitted_with["takes_out_of_step"] = takes_out_of_step(x[2:], ["q", "q"])
    assert Cal.end_window_hint(cal, InferConfig()) is None  # in step
    assert Cal.end_window_hint(Cal.Calibration(0.1), InferConfig()) is None  # one take a class, or an older file


def test_offset_in_closed_form_is_the_map_translation(small):
    from scipy.optimize import minimize

    _, mem, ds = small
    lam = 5.0
    cfg = InferConfig(cost="grid", time_scales=(1.0,), time_shifts=(0.0,), velocity_weight=1.0, offset_prior=lam)
    hyp = Hyp.Hypotheses.build(mem, cfg, None, mem.steps)
    y = mem.scaler.to_norm(ds.trajectories[:1].astype(np.float64)) + np.array([0.05, -0.03, 0.0])
    c = batch_costs(hyp, y)
    n = 40
    f = Hyp.features(y, 1.0)[0, :n]
    for j in range(3):
        g = hyp.bank[0, j, :n]

        def cost(o):
            d = f - g
            d[:, :3] -= o  # a translation moves positions only
            return (d**2).sum() + lam * (o**2).sum()

        best = minimize(cost, np.zeros(3), method="BFGS").fun
        assert c[0, n - 1, hyp.cls[j]] == pytest.approx(best, rel=1e-6, abs=1e-9)


def test_demo_C_gradient_matches_autograd(small):
    from cernet_cli.model.bptt import Want, loss_and_grads

    _, mem, ds = small
    net = mem.net
    y = torch.as_tensor(mem.scaler.to_norm(ds.trajectories.astype(np.float64)), dtype=net.W_o.dtype)
    C = torch.eye(3, dtype=net.W_o.dtype) + 0.1 * torch.randn(
        3, 3, generator=torch.Generator().manual_seed(1), dtype=net.W_o.dtype
    )
    T = y.shape[1]
    _, _, dC, _ = loss_and_grads(
        net, C.unsqueeze(0), y.unsqueeze(0), Want(want_params=False, want_C=True, feedback=False), weight=1.0 / T
    )
    Ca = C.clone().requires_grad_(True)
    pred, _, _ = net(Ca.unsqueeze(0), steps=T)
    (0.5 * ((pred[0] - y) ** 2).sum() / T).backward()
    assert torch.allclose(dC[0], Ca.grad, rtol=1e-4, atol=1e-6)
    # and fitting lowers the reconstruction error of each demonstration
    C_fit = Hyp.fit_demo_C(mem, y.numpy(), [0, 1, 2], iters=30, lr=0.05)

    def err(C_):
        return ((Hyp.generate(mem, C_, T) - y.numpy()) ** 2).mean()

    assert err(C_fit) < err(np.eye(3))


def test_fit_temperature_recovers_a_known_one():
    rng = np.random.default_rng(0)
    costs = rng.uniform(0, 4, size=(4000, 5))
    p = Temp.probabilities(costs, 0.7)
    truth = np.array([rng.choice(5, p=q) for q in p])
    assert Temp.fit_temperature(costs, truth) == pytest.approx(0.7, rel=0.1)


def test_seeded_recognition_run_above_chance_and_live_equals_batch(small, tmp_path):
    from cernet_cli.data.truth import truth_array
    from cernet_cli.robot.registry import make_backend

    root, mem, ds = small
    labels = [c for c in "aco" for _ in range(4)]
    obs = make_backend("sim").simulate_demonstrations(truth_array(ds, labels, mem.steps), "human", seed=3)
    cfg = InferConfig()
    cal = Cal.calibrate(mem, ds.trajectories, ds.labels, cfg)
    res = Rec.synthesis_batch(mem, obs, cfg, cal)
    truth = np.array(mem.class_ids(labels))
    acc = float((res.C_history[:, -1].argmax(-1) == truth).mean())
    assert acc >= 0.75  # chance: 1/3
    assert np.allclose(res.C_history.sum(-1), 1, atol=1e-5) and res.temperature == cal.temperature
    curve = cal.temperature_curve  # one temperature per 10 % observed, used step by step
    assert len(curve.steps) == 10 and not curve.is_flat and cal.temperature == curve.at(mem.steps)
    for t in (0, 30, 99):
        assert np.allclose(res.C_history[:, t], Temp.probabilities(res.cost_history[:, t], curve.at(t + 1)), atol=1e-4)
    rec = Rec.SynthesisRecogniser(mem, cfg, mem.steps, cal)
    steps = [rec.observe(x) for x in obs[5]]
    assert np.allclose(np.stack([s.C for s in steps]), res.C_history[5], atol=1e-5)
    flat = Rec.synthesis_batch(mem, obs[:2], InferConfig(temperature=0.5), cal)  # --temperature: a flat override
    assert flat.temperature == 0.5 and flat.temperature_curve == {"steps": [1], "temperature": [0.5], "fraction": [0.01]}
    assert steps[-1].top1 == mem.classes[int(res.C_history[5, -1].argmax())]
    # the paper's rule stays available
    from cernet_cli.inference.reconstruction import Recogniser

    assert isinstance(Rec.make_recogniser(mem, InferConfig(method="past")), Recogniser)
    assert InferConfig.paper().method == "past"


def test_calibration_is_stored_beside_the_checkpoint(small):
    root, mem, ds = small
    cfg = InferConfig(velocity_weight=3.0)
    demos = Cal.calibrate(mem, np.concatenate([ds.trajectories] * 2), ds.labels * 2, cfg, iters=5)
    assert demos.demo_C.shape == (6, 3) and demos.fitted_with["hypotheses"] == "demos"
    p = Cal.save_calibration(mem, demos)
    assert p.name.endswith(".recognition.json")
    back = Cal.load_calibration(mem)
    assert back.temperature == pytest.approx(demos.temperature) and np.allclose(back.demo_C, demos.demo_C, atol=1e-6)
    assert Cal.calibration_for(mem, cfg).temperature == pytest.approx(demos.temperature)  # settings match: reused
    refit = Cal.calibration_for(mem, InferConfig(velocity_weight=4.0))  # else refitted on the data
    assert refit.fitted_with["velocity_weight"] == 4.0 and refit.fitted_with["demonstrations"] == 3
    with pytest.raises(ValueError):
        Hyp.Hypotheses.build(mem, InferConfig(hypotheses="demos"), None, 10)
    p.unlink()


def test_calibrate_takes_its_fit_settings_as_one_object(small):
    _, mem, ds = small
    cfg = InferConfig(velocity_weight=3.0)
    a = Cal.calibrate(mem, ds.trajectories, ds.labels, cfg, fit=Cal.CalibrationFit(level="low", copies=1, seed=4))
    assert a.fitted_with["augment"] == {"level": "low", "copies": 1, "seed": 4, "takes": "lone"}
    assert a.fitted_with["temperature_fit"] == Cal.CalibrationFit(copies=1).temperature_fit()
    # the copies are part of the fit: a calibration stored with other copies than the default's is
    # stale (find_calibration refits it when it finds the training data)
    assert a.fitted_with["temperature_fit"] != Cal.CalibrationFit().temperature_fit()
    # the fit's fields are not keywords of calibrate (one way in: the CalibrationFit)
    for old in ({"augment_level": "low"}, {"copies": 1}, {"seed": 4}):
        with pytest.raises(TypeError, match=next(iter(old))):
            Cal.calibrate(mem, ds.trajectories, ds.labels, cfg, **old)


def test_an_old_flat_calibration_is_refitted_or_used_flat(small, monkeypatch):
    """A stored calibration of format /1 (one temperature), fitted with today's settings: refitted
    as a curve (its per-demo class vectors reused) when the training data is found, else used flat."""
    from cernet_cli.data import provenance

    root, mem, ds = small
    cfg = InferConfig()
    new = Cal.calibrate(mem, np.concatenate([ds.trajectories] * 2), ds.labels * 2, cfg, iters=5)
    old = {**new.to_json(), "format": "cernet-recognition/1", "temperature": 0.123}
    del old["temperature_curve"], old["steps"], old["fitted_with"]["temperature_fit"]
    p = Cal.calibration_path(mem)
    try:
        p.write_text(json.dumps(old))
        assert Cal.load_calibration(mem).temperature_curve == Temp.TemperatureCurve.flat(0.123)

        class Missing:
            dataset, reason = None, "the training data is not found"

        monkeypatch.setattr(provenance, "resolve", lambda m: Missing())
        cal, why = Cal.find_calibration(mem, cfg, save=False)
        assert why is None and cal.temperature_curve.is_flat and cal.temperature == 0.123
        monkeypatch.undo()
        cal, why = Cal.find_calibration(mem, cfg, save=False)  # the model's train.npz: refitted as a curve
        assert why is None and not cal.temperature_curve.is_flat and cal.fitted_with["temperature_fit"]["kind"] == "power"
    finally:
        p.unlink(missing_ok=True)


def test_the_velocity_weight_is_fitted_with_the_temperature(small, monkeypatch):
    """By default (no weight given) calibration fits the cost's velocity weight too: of
    VELOCITY_WEIGHTS, the one whose fitted curve has the lowest NLL on the calibration takes;
    recognition then scores with it.  A weight given is kept.  A calibration stored before the
    weight was fitted (at 5) is used at 5 when the training data is gone, refitted when found."""
    from cernet_cli.data import provenance
    from cernet_cli.inference.config import VELOCITY_WEIGHTS

    _, mem, ds = small
    x, labels = np.concatenate([ds.trajectories] * 2), ds.labels * 2
    cal = Cal.calibrate(mem, x, labels, InferConfig(), iters=5)
    nll = cal.fitted_with["velocity_weight_nll"]
    assert list(nll) == [f"{w:g}" for w in VELOCITY_WEIGHTS] and cal.fitted_with["velocity_weight"] is None
    assert cal.velocity_weight == min(VELOCITY_WEIGHTS, key=lambda w: nll[f"{w:g}"])
    cls = np.array(mem.class_ids(labels))
    for w in VELOCITY_WEIGHTS:  # each NLL is the one of the curve fitted at that weight, by hand
        one = Cal.calibrate(mem, x, labels, InferConfig(velocity_weight=w), demo_C=cal.demo_C)
        assert list(one.fitted_with["velocity_weight_nll"]) == [f"{w:g}"] and one.velocity_weight == w
        _, costs, truth = Cal.calibration_costs(mem, InferConfig(velocity_weight=w), one, x, cls, Cal.CalibrationFit())
        steps = Cal.CalibrationFit().steps(x.shape[1])
        z = -costs[:, [n - 1 for n in steps]] / np.array([one.curve.at(n) for n in steps])[None, :, None]
        logp = z - z.max(-1, keepdims=True) - np.log(np.exp(z - z.max(-1, keepdims=True)).sum(-1, keepdims=True))
        assert -logp[np.arange(len(truth)), :, truth].mean() == pytest.approx(nll[f"{w:g}"], abs=1e-4)
    res = Rec.synthesis_batch(mem, ds.trajectories, InferConfig(), cal)
    fixed = Rec.synthesis_batch(mem, ds.trajectories, InferConfig(velocity_weight=cal.velocity_weight), cal)
    assert res.hypotheses["velocity_weight"] == cal.velocity_weight and np.allclose(res.cost_history, fixed.cost_history)
    other = next(w for w in VELOCITY_WEIGHTS if w != cal.velocity_weight)
    assert (
        Rec.synthesis_batch(mem, ds.trajectories, InferConfig(velocity_weight=other), cal).hypotheses["velocity_weight"] == other
    )
    assert Cal.Calibration.from_json(json.loads(json.dumps(cal.to_json()))).velocity_weight == cal.velocity_weight
    assert Hyp.Hypotheses.build(mem, InferConfig(), None, 10).cfg.velocity_weight == 5.0  # uncalibrated
    old = cal.to_json()  # as stored before the weight was fitted
    del old["velocity_weight"], old["fitted_with"]["velocity_weight_nll"]
    old["fitted_with"]["velocity_weight"] = 5.0
    p = Cal.calibration_path(mem)
    try:
        p.write_text(json.dumps(old))

        class Missing:
            dataset, reason = None, "the training data is not found"

        monkeypatch.setattr(provenance, "resolve", lambda m: Missing())
        used, why = Cal.find_calibration(mem, InferConfig(), save=False)
        assert why is None and used.velocity_weight == 5.0
        assert Rec.synthesis_batch(mem, ds.trajectories, InferConfig(), used).hypotheses["velocity_weight"] == 5.0
        monkeypatch.undo()
        refit, why = Cal.find_calibration(mem, InferConfig(), save=False)  # the model's train.npz: the weight fitted
        assert why is None and refit.fitted_with["velocity_weight"] is None and refit.velocity_weight in VELOCITY_WEIGHTS
    finally:
        p.unlink(missing_ok=True)


def test_recognise_takes_its_scoring_one_way_a_scoring(small):
    from cernet_cli.experiments.recognise import Scoring, Trials, recognise

    _, mem, ds = small
    trials = Trials(ds.trajectories.astype(np.float64), list(ds.labels), "train")
    cal = Cal.Calibration(0.05)
    a = recognise(mem, trials, InferConfig(), Scoring(dtw=False, commit_at=0.9), calibration=cal)
    assert a.dtw_nn is None and a.stats["early"]
    with pytest.raises(TypeError):
        recognise(mem, trials, InferConfig(), calibration=cal, dtw=False, commit_at=0.9)  # the keyword form is gone
    for bad, field in ((dict(commit_at=1.5), "commit_at"), (dict(dtw="yes"), "dtw"), (dict(truth="builtin"), "truth")):
        with pytest.raises(ValueError, match=field):
            Scoring(**bad)  # checked once, when built
    assert a.summary()["temperature_curve"] == {"steps": [1], "temperature": [0.05]}
    with pytest.raises(TypeError):
        recognise(mem, trials, InferConfig(), ds)  # a Dataset where Scoring goes (a Scoring holds the truth)
    with pytest.raises(TypeError):
        recognise(mem, trials, InferConfig(), calibration=cal, refrence=ds)


def test_infer_json_is_consistent(small, tmp_path):
    from cernet_cli.cli import app

    root, mem, ds = small
    js = tmp_path / "s.json"
    r = CliRunner().invoke(
        app,
        [
            "infer",
            "--model",
            str(root / "model"),
            "--backend",
            "sim",
            "--letter-trials",
            "3",
            "--commit-at",
            "0.9",
            "--json",
            str(js),
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert r.exit_code == 0, r.output
    s = json.loads(js.read_text())
    m = np.array(s["confusion"]["matrix"])
    assert s["method"] == "synthesis" and s["trials"] == 9 == m.sum()
    assert np.trace(m) / m.sum() == pytest.approx(s["top1"])
    assert [c["fraction"] for c in s["calibration"]] == [0.25, 0.5, 0.75, 1.0]
    assert s["calibration"][-1]["accuracy"] == pytest.approx(s["top1"])
    assert s["accuracy_vs_fraction"][-1]["top1"] == pytest.approx(s["top1"])
    assert 0 < s["early"]["earliness"] <= 1 and s["early"]["threshold"] == 0.9
    assert [d["mode"] for d in s["dtw_nn_open_end"]] == ["open_end"] * 4
    assert s["hypotheses"]["kind"] == "onehot" and s["temperature"] > 0
    stored = Cal.load_calibration(mem)  # the weight the calibration fitted is the one the cost used
    assert stored.fitted_with["velocity_weight"] is None and s["hypotheses"]["velocity_weight"] == stored.velocity_weight
    assert f"velocity weight {stored.velocity_weight:g} (fitted)" in " ".join(r.output.split())  # however rich wraps it
    curve = s["temperature_curve"]  # the curve recognition used, and its value at 100 % as `temperature`
    assert curve["fraction"] == list(Temp.TEMPERATURE_GRID) and curve["steps"] == list(range(10, 101, 10))
    assert curve["temperature"][-1] == pytest.approx(s["temperature"]) and len(set(curve["temperature"])) > 1
    assert "commit at p >= 0.9" in r.output
    r = CliRunner().invoke(
        app, ["infer", "--model", str(root / "model"), "--live", "--letters", "c", "--commit-at", "0.5", "--json", str(js)]
    )
    assert r.exit_code == 0, r.output
    live = json.loads(js.read_text())
    assert live["method"] == "synthesis" and 1 <= live["commit"]["step"] <= 100 and live["commit"]["label"] in "aco"
    assert live["velocity_weight"] == stored.velocity_weight


def test_infer_end_window_reaches_the_cost_and_the_calibration(small, tmp_path):
    from cernet_cli.cli import app

    root, mem, ds = small
    js = tmp_path / "e.json"
    args = ["infer", "--model", str(root / "model"), "--letter-trials", "2", "--json", str(js), "--out", str(tmp_path / "o")]
    r = CliRunner().invoke(app, [*args, "--end-window", "0.1"])
    assert r.exit_code == 0, r.output
    s = json.loads(js.read_text())
    assert s["config"]["end_window"] == 0.1 and "end within +-0.1 n" in " ".join(r.output.split())
    stored = Cal.load_calibration(mem)  # fitted with the window (a bare infer refits it without)
    assert stored.fitted_with["end_window"] == 0.1
    assert not Cal._same_settings(stored, InferConfig()) and Cal._same_settings(stored, InferConfig(end_window=0.1))
    r = CliRunner().invoke(app, [*args, "--cost", "grid", "--end-window", "0.1"])
    assert r.exit_code != 0 and "end_window" in r.output and "Traceback" not in r.output
    Cal.calibration_path(mem).unlink()


def test_calibration_scores_each_demo_without_its_own_hypothesis(small):
    """The temperature is fitted as for a new take: a copy of demo i is not matched by the
    hypothesis fitted to demo i itself when its class has other demos."""
    _, mem, ds = small
    cfg = InferConfig(velocity_weight=3.0)
    x, labels = np.concatenate([ds.trajectories] * 2).astype(np.float64), ds.labels * 2
    cal = Cal.calibrate(mem, x, labels, cfg, iters=5)
    assert cal.fitted_with["rule"] == Cal.CALIBRATION_RULE
    hyp = Hyp.Hypotheses.build(mem, cfg, cal, mem.steps)
    cls = np.array(mem.class_ids(labels))
    own = Cal._own_hypothesis(hyp, cls, True)
    assert hyp.kind == "demos" and own.sum() == 6 and all(own[i, i] for i in range(6))
    y = mem.scaler.to_norm(x[:2])
    full, loo = batch_costs(hyp, y), batch_costs(hyp, y, own[:2])
    assert np.all(loo >= full - 1e-12)
    for i in range(2):  # the true class's cost: its other demo's alone
        other = Hyp.Hypotheses(mem, cal.demo_C[[i + 3]], cls[[i + 3]], mem.steps, cfg)
        k = cls[i]
        assert np.allclose(loo[i, :, k], batch_costs(other, y[[i]])[0, :, k])
    assert not Cal._own_hypothesis(hyp, np.arange(6) % 6, True).any()  # one demo per class: nothing left out
