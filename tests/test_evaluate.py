"""`cernet evaluate`: tables, DTW convention, single-vs-multi tests, DMP peer, report and figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cernet_cli.data.dataset import load_dataset, save_dataset
from cernet_cli.experiments.tables import EvaluateConfig, compare, evaluate, load_run
from cernet_cli.metrics.dtw import dtw_matrix, dtw_score
from cernet_cli.report.markdown import Report, fmt_p, fmt_pm
from cernet_cli.training.config import TrainConfig
from cernet_cli.training.loop import train

LETTERS = "bem"
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """2 presets (A single, D multi) x 2 seeds x 3 epochs on three built-in letters, evaluated once."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny ops: extra threads only spin against each other on a busy machine
    root = tmp_path_factory.mktemp("eval")
    data = save_dataset(load_dataset("builtin").select(LETTERS), root / "three.npz")
    for p in "AD":
        train(TrainConfig(preset=p, seeds=2, epochs=3), str(data), out=root / "runs" / p)
    res = evaluate([root / "runs" / "A", root / "runs" / "D"], str(data), "sim", out=root / "report")
    yield root, data, res
    torch.set_num_threads(threads)


def test_report_figures_and_json(tiny):
    root, _, res = tiny
    rep = Path(res["report"])
    assert rep == root / "report" / "report.md" and rep.exists()
    md = rep.read_text()
    for key in ("letters", "loss", "perturbation"):
        png = root / "report" / res["figures"][key]
        assert png.read_bytes()[:8] == PNG and png.stat().st_size > 5000
        assert f"]({res['figures'][key]})" in md  # embedded, relative to the report
    assert "Table II" in md and "Table III" in md and "A vs D" in md
    # one take per letter: the fidelity against the other classes, no class-mean yardstick ("-")
    assert "Memory fidelity" in md and "class mean" in md and res["fidelity"]["A"]["ratio_class_mean"] is None
    saved = json.loads((root / "report" / "evaluation.json").read_text())
    assert set(saved) >= {"table2", "table3_sim", "single_vs_multi", "peers", "perturbation", "figures", "report"}
    assert saved["table3_sim"]["D"]["mean"] == pytest.approx(res["table3_sim"]["D"]["mean"])


def test_table2_is_the_seeds_min_loss(tiny):
    root, _, res = tiny
    t2 = res["table2"]
    assert set(t2) == {"A", "D"}
    for p in "AD":
        losses = [json.loads((root / "runs" / p / f"seed_{s:02d}.json").read_text())["min_loss"] for s in (0, 1)]
        assert t2[p]["min_loss"] == pytest.approx(losses)
        assert t2[p]["mean"] == pytest.approx(np.mean(losses))
        assert t2[p]["sd"] == pytest.approx(np.std(losses, ddof=1))
        assert t2[p]["n_seeds"] == 2 and t2[p]["epochs"] == 3
    assert t2["A"]["paper_mean"] == pytest.approx(7.51e-3) and t2["D"]["paper_sd"] == pytest.approx(2.59e-3)


def test_table3_shapes_and_closed_loop(tiny):
    _, _, res = tiny
    for p in "AD":
        t3 = res["table3_sim"][p]
        D = np.array(t3["dtw"])
        assert D.shape == (2, len(LETTERS), 3)  # seeds x letters x axes
        assert np.all(D > 0)
        assert t3["mean"] == pytest.approx(D.mean()) and t3["sd"] == pytest.approx(D.std(ddof=1))
        assert t3["letters"] == list(LETTERS)
        # closed loop through the arm is not the model's open loop playback
        assert t3["mean"] != pytest.approx(t3["open_loop_mean"], rel=1e-6)
    assert res["table3_sim"]["F" if "F" in res["table3_sim"] else "D"]["paper_mean"] == pytest.approx(0.107)


def test_single_vs_multi_p_values(tiny):
    _, _, res = tiny
    (t,) = res["single_vs_multi"]
    assert (t["single"], t["multi"]) == ("A", "D")
    assert t["n_single"] == t["n_multi"] == 2 * len(LETTERS)
    for k in ("mannwhitney_p", "mannwhitney_p_multi_lower", "welch_p"):
        assert 0.0 <= t[k] <= 1.0


def test_dmp_peer_and_perturbation(tiny):
    _, _, res = tiny
    d = res["peers"]["dmp"]
    assert np.array(d["dtw"]).shape == (len(LETTERS), 3)
    assert d["open_mean"] < 0.03 and d["mean"] < 0.05  # a DMP reproduces its own letter well
    assert d["fit_ms_per_letter"] > 0 and d["rollout_ms_per_letter"] > 0
    pert = res["perturbation"]
    assert pert["perturbation"]["start"] == 40 and pert["perturbation"]["end"] == 45
    assert list(pert["modes"])[0].startswith("D")  # the multi model leads
    assert "open_loop" in pert["modes"]


def test_dtw_convention_known_inputs():
    rng = np.random.default_rng(0)
    a = np.cumsum(rng.normal(size=(100, 3)) * 1e-3, axis=0)
    assert np.all(dtw_matrix(a[None], a[None]) == 0)
    flat = np.zeros((100, 3))
    off = flat + np.array([0.02, 0.0, 0.0])  # constant 2 cm offset on x
    D = dtw_matrix(off[None], flat[None])
    assert D[0] == pytest.approx([0.02 * np.sqrt(100), 0, 0])  # sqrt(sum of squared differences)
    b = a + np.array([0.01, -0.02, 0.005])
    from dtaidistance import dtw

    ref = [dtw.distance(b[:, i].astype(np.double), a[:, i].astype(np.double)) for i in range(3)]
    assert dtw_matrix(b[None], a[None])[0] == pytest.approx(ref)
    assert dtw_score(b, a) == pytest.approx(np.mean(ref))


def test_compare_detects_a_difference():
    rng = np.random.default_rng(1)
    single, multi = rng.normal(0.10, 0.02, 52), rng.normal(0.05, 0.02, 52)
    c = compare(single, multi)
    assert c["multi_better"] and c["mannwhitney_p"] < 1e-6 and c["welch_p"] < 1e-6
    assert c["mannwhitney_p_multi_lower"] < c["mannwhitney_p"]
    same = compare(single, rng.permutation(single))
    assert same["mannwhitney_p"] > 0.9 and same["welch_p"] > 0.9


def test_load_run_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        load_run(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no seed_"):
        load_run(tmp_path)


def test_cli_evaluate(tiny, tmp_path):
    from cernet_cli.cli import app

    root, data, _ = tiny
    out = tmp_path / "cli"
    r = CliRunner().invoke(
        app,
        [
            "evaluate",
            "--runs",
            str(root / "runs"),
            "--data",
            str(data),
            "--no-dmp",
            "--perturb",
            "none",
            "--out",
            str(out),
            "--json",
            str(tmp_path / "e.json"),
        ],
    )
    assert r.exit_code == 0, r.output
    j = json.loads((tmp_path / "e.json").read_text())
    assert set(j["table2"]) == {"A", "D"} and j["peers"] == {} and j["perturbation"] is None
    assert (out / "report.md").exists() and "perturbation" not in j["figures"]
    assert "memory fidelity" in r.output and "mean take would score" not in r.output
    bad = CliRunner().invoke(app, ["evaluate", "--runs", str(tmp_path / "missing"), "--out", str(tmp_path / "rep")])
    assert bad.exit_code == 2 and "not a run folder" in " ".join(bad.output.split())
    assert not (tmp_path / "rep").exists()  # nothing written for a bad run folder


def test_report_writer(tmp_path):
    rep = Report("T", tmp_path / "r")
    rep.table(["a", "b"], [["x|y", 1]])
    with pytest.raises(ValueError, match="2 columns"):
        rep.table(["a", "b"], [[1]])
    with pytest.raises(FileNotFoundError):
        rep.image(tmp_path / "none.png")
    fig = rep.figure_path("f/one.png")
    fig.write_bytes(PNG)
    rep.image(fig, "cap")
    md = rep.write().read_text()
    assert "| x\\|y | 1 |" in md and "![cap](f/one.png)" in md
    assert fmt_pm(0.00026, 0.0001, 1e3) == "0.26 ± 0.10" and fmt_p(1e-9) == "< 1e-8"


def test_primitives_reproduce_a_letter():
    from cernet_cli.baselines.dmp import reproduce

    ref = load_dataset("builtin").select("b").trajectories.astype(np.float64)
    for method in ("dmp", "promp"):
        r = reproduce(ref, 0.05, method)
        assert r.trajectories.shape == ref.shape and r.fit_s.shape == (1,)
        assert dtw_matrix(r.trajectories, ref).mean() < 0.02
        assert np.allclose(r.trajectories[:, 0], ref[:, 0], atol=0.01)  # starts where the letter starts
    with pytest.raises(ValueError, match="unknown primitive"):
        reproduce(ref, 0.05, "gmm")


# --- a safety stop in one run (issue 26) ---------------------------------------------------------
def _wild_backends(monkeypatch, simulated: bool):
    """`sim`, whose measured tip jumps 0.5 m out of the box during the second letter it draws."""
    from dataclasses import replace

    import cernet_cli.robot.registry as R
    from cernet_backends.sim import SimBackend
    from cernet_cli.robot.registry import BackendEntry

    class Wild(SimBackend):
        name = "wild"
        features = replace(SimBackend.features, simulated=simulated)
        homes = ticks = 0

        def home(self):
            type(self).homes += 1
            type(self).ticks = 0
            super().home()

        def tick(self):
            type(self).ticks += 1
            super().tick()

        def observe(self):
            x = super().observe()
            return x + [0.5, 0, 0] if type(self).homes == 2 and type(self).ticks > 25 else x

    class _EP:
        def load(self):
            return Wild

    monkeypatch.setattr(R, "discover", lambda: {"wild": BackendEntry("wild", "x:Wild", None, _EP())})
    return Wild


def test_evaluate_goes_on_past_a_safety_stop_in_simulation_and_stops_on_a_robot(tiny, tmp_path, monkeypatch):
    from cernet_cli.experiments.generate import GenerationAborted
    from cernet_cli.robot.loop import SafetyStop

    root, data, clean = tiny
    _wild_backends(monkeypatch, simulated=True)
    res = evaluate(
        [root / "runs" / "A"], str(data), "wild", out=tmp_path / "rep", config=EvaluateConfig(dmp=False, perturb=False)
    )
    (f,) = res["table3_sim"]["A"]["failed"]
    assert (f["seed"], f["letter"]) == (0, "e") and "left the workspace box" in f["reason"]
    D = np.array(res["table3_sim"]["A"]["dtw"])  # (seeds, letters, axes)
    assert np.isnan(D[0, 1]).all() and np.isfinite(D[0, [0, 2]]).all() and np.isfinite(D[1]).all()
    assert D[1].tolist() == clean["table3_sim"]["A"]["dtw"][1]  # the runs after it are as without the stop
    assert np.isfinite(res["table3_sim"]["A"]["mean"])
    report = Path(res["report"]).read_text()
    assert "tripped a safety stop" in report and "left the workspace box" in report
    _wild_backends(monkeypatch, simulated=False)  # a real robot: the stop stays a stop
    with pytest.raises(GenerationAborted) as e:
        evaluate([root / "runs" / "A"], str(data), "wild", out=tmp_path / "rep2", config=EvaluateConfig(dmp=False, perturb=False))
    assert isinstance(e.value.__cause__, SafetyStop)


def test_evaluate_takes_its_settings_one_way_an_evaluate_config(monkeypatch):
    import dataclasses

    import cernet_cli.experiments.tables as T

    seen = []
    monkeypatch.setattr(T, "_evaluate", lambda *a: seen.append(a) or {})
    want = T.EvaluateConfig(dmp=False, perturb=False, command="cernet evaluate")
    T.evaluate(["r"], "builtin", "sim", None, "out", config=want)
    T.evaluate(["r"], "builtin", "sim", None, "out")
    assert seen[0][5] == want and seen[1][5] == T.EvaluateConfig()
    with pytest.raises(TypeError):
        T.evaluate(["r"], dmp=False)  # the keyword form is gone: a field is not a keyword of evaluate()
    with pytest.raises(TypeError, match="EvaluateConfig"):
        T.evaluate(["r"], config={"dmp": False})
    with pytest.raises(dataclasses.FrozenInstanceError):
        want.dmp = True  # checked once, when built: it does not change after
    for bad, field in ((dict(dmp="no"), "dmp"), (dict(dmp_weights=0), "dmp_weights"), (dict(perturbation="x"), "perturbation")):
        with pytest.raises(ValueError, match=field):
            T.EvaluateConfig(**bad)
