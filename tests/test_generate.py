"""Closed-loop generation and perturbation: what is fed back, the disturbances, the metrics."""

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cernet_backends.sim import SimBackend
from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset
from cernet_cli.experiments.generate import LiveOptions, generate
from cernet_cli.experiments.perturb import perturb
from cernet_cli.metrics.dtw import dtw_score
from cernet_cli.metrics.recovery import Perturbation, parse_direction, recovery_metrics
from cernet_cli.model.memory import StepOutput
from cernet_cli.robot.loop import session

T = 100


def _reference():
    t = np.linspace(0, 1, T)[:, None]
    base = np.array([0.33, 0.24, -0.34])
    return np.stack([base + np.hstack([0.06 * t, 0.03 * np.sin(2 * np.pi * t * (k + 1)), 0 * t]) for k in range(3)])


class FakeStepper:
    """Predicts the reference, shifted by a fraction of the last prediction error (like a
    posterior update), and remembers what it was fed."""

    def __init__(self, ref, gain):
        self.ref, self.gain, self.t, self.corr = ref, gain, 0, np.zeros(3)
        self.fed = []

    def predict(self):
        return (self.ref[min(self.t, len(self.ref) - 1)] + self.corr)[None]

    def observe(self, obs):
        x = self.predict()[0]
        self.fed.append(None if obs is None else np.array(obs[0]))
        eps = np.zeros(3) if obs is None else x - obs[0]
        self.corr = -self.gain * eps  # pulled towards where the arm really is
        self.t += 1
        return StepOutput(x[None], eps[None], np.array([[np.linalg.norm(eps), 0.0]]))


class FakeMemory:
    def __init__(self, gain=0.5):
        self.ref = _reference()
        self.classes = list("abc")
        self.steps = T
        self.gain = gain
        self.config = type("Cfg", (), {"nodes": [10, 5], "preset": "fake"})()
        self.meta = {}
        self.steppers = []

    def class_ids(self, labels):
        bad = [l for l in labels if l not in self.classes]
        if bad:
            raise ValueError(f"unknown class(es) {bad}")
        return [self.classes.index(l) for l in labels]

    def start(self, labels):
        s = FakeStepper(self.ref[self.classes.index(labels[0])], self.gain)
        self.steppers.append(s)
        return s


def test_dtw_score_is_the_papers_convention():
    g = np.zeros((T, 3))
    r = np.tile([0.01, 0.02, 0.03], (T, 1))
    assert dtw_score(g, r) == pytest.approx(0.02 * np.sqrt(T))
    ref = _reference()[0]
    assert dtw_score(ref, ref) == 0.0
    from dtaidistance import dtw

    shifted = np.roll(ref, 3, axis=0)
    expect = np.mean([dtw.distance(shifted[:, d].copy(), ref[:, d].copy()) for d in range(3)])
    assert dtw_score(shifted, ref) == pytest.approx(expect)
    assert dtw_score(shifted, ref) < np.mean(np.sqrt(((shifted - ref) ** 2).sum(0)))  # warping helps


def test_measured_position_is_fed_back_never_the_prediction():
    mem = FakeMemory()
    with session(SimBackend(lag=0.08, noise=0.0005, seed=1)) as b:
        g = generate(mem, b, "ab")
    assert g.observed.shape == (2, T, 3) and g.layer_error.shape == (2, T, 2)
    for s, obs, pred in zip(mem.steppers, g.observed, g.predictions):
        fed = np.array(s.fed)
        np.testing.assert_allclose(fed, obs)  # what the sensors measured
        assert np.abs(fed - pred).max() > 1e-3  # ... which is not the prediction
    assert dtw_score(g.observed[0], mem.ref[0]) < 0.02  # and it still draws the letter
    assert g.clipping["commands"] >= 2 * T


def test_open_loop_gets_no_observation():
    mem = FakeMemory()
    with session(SimBackend()) as b:
        g = generate(mem, b, "a", closed_loop=False)
    assert all(f is None for f in mem.steppers[0].fed)
    assert np.all(g.eps == 0)


def test_offset_is_added_to_the_observation_only_during_the_window():
    mem = FakeMemory()
    p = Perturbation("offset", 0.03, "-y", 40, 45)
    with session(SimBackend()) as b:
        g = generate(mem, b, "a", perturbation=p)
    fed = np.array(mem.steppers[0].fed)
    diff = fed - g.observed[0]
    np.testing.assert_allclose(diff[40:46], np.tile([0, -0.03, 0], (6, 1)), atol=1e-12)
    assert np.abs(diff[:40]).max() == 0 and np.abs(diff[46:]).max() == 0


def test_push_moves_the_arm_and_closed_loop_recovers():
    p = Perturbation("push", 0.03, "z")
    with session(SimBackend()) as b:
        res = perturb({"model": FakeMemory()}, b, "ab", p, truth=Dataset(_reference(), list("abc")))
    modes = res["modes"]
    assert set(modes) == {"model", "open_loop"}
    clean, pert = res["runs"]["model"]
    dev = np.linalg.norm(pert.observed - clean.observed, axis=-1)
    assert dev[:, :40].max() < 1e-9  # nothing before the push
    assert 0.03 - 1e-6 < dev[:, 40:46].max() < 0.06  # the model gives way a little
    clean_ol, pert_ol = res["runs"]["open_loop"]  # open loop: exactly the push
    dev_ol = np.linalg.norm(pert_ol.observed - clean_ol.observed, axis=-1)
    np.testing.assert_allclose(dev_ol[:, 40:46], 0.03, atol=1e-4)
    assert dev_ol[:, 60:].max() < 1e-4
    for mode in modes.values():
        for v in mode["per_letter"].values():
            assert 0.03 - 1e-6 < v["peak_deviation"] < 0.06
            assert v["recovery_steps"] is not None and v["recovery_steps"] < 40
    assert modes["model"]["summary"]["dtw_after_mean"] > modes["model"]["summary"]["dtw_after_unperturbed_mean"]


def test_recovery_metrics():
    clean = np.zeros((T, 3))
    pert = clean.copy()
    pert[40:46, 0] = 0.03
    pert[46:50, 0] = [0.02, 0.01, 0.006, 0.004]
    p = Perturbation("push", 0.03, "x")
    m = recovery_metrics(pert, clean, clean, p, tolerance=0.005)
    assert m["peak_deviation"] == pytest.approx(0.03) and m["peak_step"] == 40
    assert m["recovery_steps"] == 3  # 46, 47, 48 still out; 49 back
    pert[-1, 0] = 0.01
    assert recovery_metrics(pert, clean, clean, p)["recovery_steps"] is None
    with pytest.raises(ValueError):
        parse_direction("w")
    np.testing.assert_allclose(parse_direction("1,1,0"), [2**-0.5, 2**-0.5, 0])
    import cernet_cli.experiments.generate as G

    assert not hasattr(G, "parse_direction") and not hasattr(G, "AXES")  # one home: metrics/recovery.py
    with pytest.raises(ValueError, match="kind"):
        Perturbation("kick")


def test_ctrl_c_keeps_the_steps_done():
    mem = FakeMemory()

    def on_step(label, t, rec):
        if label == "b" and t == 30:
            raise KeyboardInterrupt

    with session(SimBackend()) as b:
        g = generate(mem, b, "abc", options=LiveOptions(on_step=on_step))
    assert g.interrupted and g.labels == ["a", "b"] and g.steps_done == [T, 31]


# --- the CLI, on a real (untrained) checkpoint ------------------------------------------------
@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    from cernet_cli.data.dataset import content_hash
    from cernet_cli.model.checkpoint import Scaler, save_checkpoint
    from cernet_cli.model.network import CERNet, ModelConfig

    d = tmp_path_factory.mktemp("model")
    ref = _reference()
    ds = Dataset(ref, list("abc"))
    save_dataset(ds, d / "train.npz")
    torch.manual_seed(0)
    sc = Scaler.fit(ref)
    for name, preset in (("multi", "D"), ("single", "A")):
        cfg = ModelConfig.from_preset(preset)
        cfg.n_classes = 3
        save_checkpoint(
            d / name / "seed_00",
            CERNet(cfg, 1),
            0,
            {
                "classes": list("abc"),
                "scaler": {"lo": sc.lo, "hi": sc.hi},
                "dt": 0.05,
                "steps": T,
                "data": {"source": str(d / "train.npz"), "path": str(d / "train.npz"), "sha256": content_hash(ds), "n": 3},
                "seed": 0,
                "min_loss": 1.0,
            },
        )
    return d


def test_cli_generate(model_dir, tmp_path):
    from cernet_cli.cli import app

    r = CliRunner().invoke(
        app,
        [
            "generate",
            "--model",
            str(model_dir / "multi"),
            "--letters",
            "ab",
            "--out",
            str(tmp_path / "gen"),
            "--json",
            str(tmp_path / "g.json"),
        ],
    )
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "g.json").read_text())
    assert set(s["dtw"]["per_letter"]) == {"a", "b"} and s["closed_loop"]
    ds = load_dataset(tmp_path / "gen" / "generated.npz")
    assert ds.labels == ["a", "b"] and ds.trajectories.shape == (2, T, 3)
    steps = np.load(tmp_path / "gen" / "steps.npz")
    assert steps["layer_error"].shape == (2, T, 3) and steps["predictions"].shape == (2, T, 3)
    r = CliRunner().invoke(app, ["generate", "--model", str(model_dir / "multi"), "--letters", "z", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "unknown class" in r.output


def test_takes_reproduces_each_training_take_from_its_own_learnt_vector(model_dir, tmp_path, monkeypatch):
    """--takes: every training take of the letters asked, in training order, each run from the class
    vector learnt for it and scored against that take itself (a#1, a#2, ...); a model without
    per-take vectors is refused in one line."""
    from test_recipe import takes

    from cernet_cli import load_model
    from cernet_cli.cli import app
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    ds = takes(2)  # a b c a b c
    data = save_dataset(ds, tmp_path / "two.npz")
    train(
        TrainConfig(preset="A", seeds=1, epochs=20, threads=1, rule=BPTTConfig(lr=1e-2, take_codes=True)),
        str(data),
        out=tmp_path / "r",
    )
    mem = load_model(tmp_path / "r")
    V = mem.take_codes(ds.labels)
    # the API: each run starts from the vector given, and two takes of a class are two paths
    first = []  # each run's class vector, at its first step
    with session(SimBackend()) as b:
        on_step = LiveOptions(on_step=lambda l, t, r: t == 0 and first.append(r.C))
        g = generate(mem, b, ["a", "a"], class_vectors=V[[0, 3]], options=on_step)
    assert len(first) == 2 and np.allclose(first[0], V[0]) and np.allclose(first[1], V[3])
    assert np.abs(g.predictions[0] - g.predictions[1]).max() > 1e-4
    own = np.asarray(ds.trajectories[[0, 3]], dtype=np.float64)
    table = g.score(None, own)
    assert set(table["per_letter"]) == {"a#1", "a#2"}
    assert table["per_letter"]["a#2"] == pytest.approx(dtw_score(g.observed[1], own[1]))
    with pytest.raises(ValueError, match="one per label"):
        with session(SimBackend()) as b:
            generate(mem, b, ["a"], class_vectors=V[:2])
    # the CLI; its figure draws each regeneration over its own take (a panel per take)
    import cernet_cli.report.figures as figures

    drawn = {}
    real = figures.plot_letters

    def plot_letters(ds, path, **kw):
        drawn.update(ref=ds, **kw)
        return real(ds, path, **kw)

    monkeypatch.setattr(figures, "plot_letters", plot_letters)

    def summary(out: str, *flags: str) -> dict:  # `cernet generate` of the model trained here -> its --json
        args = ["generate", "--model", str(tmp_path / "r"), *flags, "--out", str(tmp_path / out)]
        r = CliRunner().invoke(app, [*args, "--json", str(tmp_path / f"{out}.json")])
        assert r.exit_code == 0, r.output
        return json.loads((tmp_path / f"{out}.json").read_text())

    s = summary("g", "--takes", "-l", "ab")
    assert s["takes"] and s["letters"] == ["a", "b", "a", "b"]
    assert set(s["dtw"]["per_letter"]) == {"a#1", "b#1", "a#2", "b#2"}
    assert load_dataset(tmp_path / "g" / "generated.npz").labels == ["a", "b", "a", "b"]
    assert drawn["ref"].labels == drawn["overlay"].labels == ["a#1", "b#1", "a#2", "b#2"]
    np.testing.assert_allclose(drawn["ref"].trajectories, ds.trajectories[[0, 1, 3, 4]])
    np.testing.assert_allclose(drawn["overlay"].trajectories, load_dataset(tmp_path / "g" / "generated.npz").trajectories)
    assert "each training take" in drawn["title"] and (tmp_path / "g" / "generated.png").is_file()
    r = CliRunner().invoke(app, ["generate", "--model", str(model_dir / "multi"), "--takes", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "keeps no class vector per take" in r.output and "Traceback" not in r.output
    # without --takes: each letter from its class's first take's vector (the take it is scored
    # against), or with --one-hot from the one-hot; a model without take vectors: the one-hot
    from cernet_cli.cli.generate import first_take_vectors

    np.testing.assert_array_equal(first_take_vectors(mem, ["b", "a", "b"]), V[[1, 0, 1]])
    assert first_take_vectors(load_model(model_dir / "multi"), ["a"]) is None
    for flags, want in ((["--one-hot"], "one-hot"), ([], "first take")):  # the default's files last
        assert summary("f", "-l", "a", *flags)["class_vectors"] == want
    with session(SimBackend()) as b:  # what the CLI's default runs: the first take's path
        first = generate(mem, b, ["a"], class_vectors=V[[0]])
    np.testing.assert_allclose(load_dataset(tmp_path / "f" / "generated.npz").trajectories[0], first.observed[0], atol=1e-9)
    r = CliRunner().invoke(
        app, ["generate", "--model", str(tmp_path / "r"), "--takes", "--one-hot", "--out", str(tmp_path / "y")]
    )
    assert r.exit_code == 2 and "give one" in r.output and "Traceback" not in r.output


def test_cli_perturb_side_by_side(model_dir, tmp_path):
    from cernet_cli.cli import app

    r = CliRunner().invoke(
        app,
        [
            "perturb",
            "--model",
            str(model_dir / "multi"),
            "--compare-model",
            str(model_dir / "single"),
            "--letters",
            "a",
            "--kind",
            "both",
            "--size",
            "0.02",
            "--direction",
            "y",
            "--out",
            str(tmp_path / "p"),
            "--json",
            str(tmp_path / "p.json"),
        ],
    )
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "p.json").read_text())
    assert set(s["kinds"]) == {"push", "offset"}
    assert set(s["kinds"]["push"]["modes"]) == {"model", "open_loop", "compare"}
    assert s["presets"] == {"model": "D", "compare": "A"}
    assert (tmp_path / "p" / "offset_compare_perturbed.npz").exists()
    # offsetting the observation cannot change an open-loop playback
    assert s["kinds"]["offset"]["modes"]["open_loop"]["summary"]["peak_deviation_mean"] < 1e-9


def test_cli_perturb_ctrl_c_keeps_the_finished_kinds(model_dir, tmp_path, monkeypatch):
    import cernet_cli.experiments.perturb as generation
    from cernet_cli.cli import app

    real = generation.perturb

    def perturb(models, backend, labels, p, **kw):
        if p.kind == "offset":  # Ctrl-C during the second disturbance kind
            raise KeyboardInterrupt
        return real(models, backend, labels, p, **kw)

    monkeypatch.setattr(generation, "perturb", perturb)
    r = CliRunner().invoke(
        app,
        [
            "perturb",
            "--model",
            str(model_dir / "multi"),
            "--letters",
            "a",
            "--kind",
            "both",
            "--no-open-loop",
            "--out",
            str(tmp_path / "p"),
            "--json",
            str(tmp_path / "p.json"),
        ],
    )
    assert r.exit_code == 130, r.output
    s = json.loads((tmp_path / "p.json").read_text())
    assert s["interrupted"] and set(s["kinds"]) == {"push"}
    assert (tmp_path / "p" / "push_model_perturbed.npz").exists()


def test_a_refused_approach_says_where_the_models_first_point_is(monkeypatch):
    """Issue 27, item 19: an untrained model's first point can lie against the robot's torso; the
    Reachy then refuses the approach from home ("no joint solution" / a 39-47° joint jump).  The
    error says so: which letter, which tick, where that point is and how far from home."""
    from cernet_cli.experiments.generate import GenerationAborted
    from cernet_cli.robot.backend import BackendError

    mem = FakeMemory()
    mem.ref = mem.ref.copy()
    mem.ref[1, 0] = [0.05, 0.0, -0.06]  # letter b starts at the torso
    b = SimBackend()
    real = b.command

    def refuse_far(x):
        if np.linalg.norm(np.asarray(x) - mem.ref[1, 0]) < 0.2:
            raise BackendError("the Reachy found no joint solution for the tip")
        return real(x)

    monkeypatch.setattr(b, "command", refuse_far)
    with session(b), pytest.raises(GenerationAborted) as e:
        generate(mem, b, "ab")
    msg = str(e.value)
    assert "no joint solution" in msg and "approach to letter 'b'" in msg and "[0.05, 0.0, -0.06]" in msg
    assert e.value.partial.finished == [0]  # letter a kept


def test_generate_and_perturb_take_their_settings_as_one_options_object():
    """generate(..., options=LiveOptions(...)) is the one way in (perturb hands its options to
    every run): the options' hooks and approach drive the loop, a keyword of a field is refused
    (no second, keyword form), and None is all the defaults."""
    seen, runs = [], []
    opts = LiveOptions(approach_steps=3, on_step=lambda l, t, r: seen.append(r.command))
    with session(SimBackend(noise=0.0)) as b:
        generate(FakeMemory(), b, "a", options=opts)
    assert len(seen) == T
    with session(SimBackend(noise=0.0)) as b:
        near = generate(FakeMemory(), b, "a", options=LiveOptions(approach_steps=0))
        far = generate(FakeMemory(), b, "a")  # the default approach: 20 moves towards the first point
    start = FakeMemory().ref[0, 0]  # the model's first point
    assert np.linalg.norm(far.observed[0, 0] - start) < np.linalg.norm(near.observed[0, 0] - start)
    with session(SimBackend()) as b:
        p = Perturbation("offset", 0.03, "z")
        on_run = LiveOptions(on_run=lambda mode, pert: runs.append((mode, pert)))
        perturb({"model": FakeMemory()}, b, "a", p, truth=Dataset(_reference(), list("abc")), options=on_run)
        assert runs == [("model", False), ("model", True), ("open_loop", False), ("open_loop", True)]
        with pytest.raises(TypeError, match="approach_steps"):
            generate(FakeMemory(), b, "a", approach_steps=3)
        with pytest.raises(TypeError, match="on_step"):
            perturb({"model": FakeMemory()}, b, "a", p, on_step=print)
        with pytest.raises(TypeError, match="LiveOptions"):
            generate(FakeMemory(), b, "a", options={"realtime": True})
        with pytest.raises(TypeError, match="LiveOptions"):
            perturb({"model": FakeMemory()}, b, "a", p, options={"realtime": True})


@pytest.mark.parametrize(
    "field, value, said",
    [
        ("approach_steps", -1, "approach_steps must be in 0.., got -1"),
        ("approach_steps", 2.5, "approach_steps must be a whole number"),
        ("future_horizon", "8", "future_horizon must be a whole number"),
        ("future_every", 0, "future_every must be in 1.., got 0"),
        ("realtime", 1, "realtime must be true or false"),
        ("limits", (0.1, 0.2), "limits must be a SafetyLimits or None"),
        ("on_step", "print", "on_step must be a function or None"),
        ("on_letter", 3, "on_letter must be a function or None"),
    ],
)
def test_live_options_are_checked_once_when_built(field, value, said):
    with pytest.raises(ValueError, match=f"LiveOptions: {said}"):
        LiveOptions(**{field: value})


def test_live_options_keep_a_numpy_count_as_an_int_and_are_frozen():
    import dataclasses

    o = LiveOptions(future_horizon=np.int64(8), future_every=np.int32(5))
    assert (o.future_horizon, o.future_every) == (8, 5) and type(o.future_every) is int
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.realtime = True
    with pytest.raises(ValueError, match="future_every must be in 1"):
        dataclasses.replace(o, future_every=0)  # a changed copy is checked again
