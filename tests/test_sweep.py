"""`cernet sweep`: grid expansion, run folders, resume, failures, local vs Ray (tiny: preset A, 4 epochs)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from typer.testing import CliRunner

from cernet_cli.cli import app
from cernet_cli.training import sweep as S

runner = CliRunner()
EPOCHS = 4


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Two letters of the built-in alphabet: a few ms an epoch for preset A."""
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.data.dataset import save_dataset

    return str(save_dataset(builtin_alphabet().select(["a", "b"]), tmp_path_factory.mktemp("d") / "ab.npz"))


def _grid(**kw):
    return {"preset": "A", "seeds": 2, "epochs": EPOCHS, **kw}


def test_grid_from_flags_is_the_product_and_drops_options_of_the_other_rule():
    specs = S.expand_grid({"preset": ["a", "D"], "rule": ["bptt", "release"], "lr": [1e-2, 3e-3], "seeds": 3})
    names = sorted(s.name for s in specs)
    # bptt: 2 presets x 2 lr; release ignores lr, so one run per preset (no duplicates)
    assert names == ["A_bptt_lr0.003", "A_bptt_lr0.01", "A_release", "D_bptt_lr0.003", "D_bptt_lr0.01", "D_release"]
    ref = next(s for s in specs if s.name == "A_release")
    assert "lr" not in ref.options and ref.seeds == 3
    assert ref.config.rule.keep == "last"
    assert next(s for s in specs if s.name == "D_bptt_lr0.003").config.rule.lr == 3e-3


def test_grid_refuses_unknown_keys_and_seed_axes():
    with pytest.raises(ValueError, match="unknown sweep key"):
        S.expand_grid({"preset": "A", "learning_rate": [1e-2]})
    with pytest.raises(ValueError, match="one value"):
        S.expand_grid({"preset": "A", "seeds": [1, 2]})
    assert S.parse_values("1e-2,3,true,none,tanh") == [1e-2, 3, True, None, "tanh"]


def test_grid_from_toml_and_flags_override(tmp_path):
    from cernet_cli.cli.sweep import build_grid

    f = tmp_path / "g.toml"
    f.write_text(
        'preset = ["A", "D"]\nrule = "bptt"\nlr = [1e-2, 3e-3]\nseeds = 2\nepochs = 7\n'
        'truncate = [10, 20]\ndata = "builtin"\nsave_every = 3\n'
    )
    grid, settings = build_grid(f, {"epochs": "5", "preset": None}, ["activation=leaky_relu"])
    assert settings == {"data": "builtin", "save_every": 3}
    specs = S.expand_grid(grid)
    assert len(specs) == 2 * 2 * 2 and {s.epochs for s in specs} == {5}
    assert {s.options["activation"] for s in specs} == {"leaky_relu"}
    assert "D_bptt_lr0.01_truncate20" in {s.name for s in specs}


def _files(folder):
    return sorted(p.name for p in folder.iterdir() if p.name != ".cernet.lock")  # the run's lock, as train's


def test_local_engine_makes_run_folders_evaluate_reads(tmp_path, data):
    from cernet_cli.cli.evaluate import expand_runs

    r = runner.invoke(
        app,
        [
            "sweep",
            "-p",
            "A,D",
            "--seeds",
            "2",
            "--epochs",
            str(EPOCHS),
            "--data",
            data,
            "--out",
            str(tmp_path),
            "--engine",
            "local",
        ],
    )
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in expand_runs([tmp_path])) == ["A_bptt", "D_bptt"]
    for name in ("A_bptt", "D_bptt"):
        run = json.loads((tmp_path / name / "run.json").read_text())
        assert run["epochs"] == EPOCHS and [s["seed"] for s in run["seeds"]] == [0, 1]
        assert _files(tmp_path / name) == [
            "run.json",
            "seed_00.json",
            "seed_00.safetensors",
            "seed_01.json",
            "seed_01.safetensors",
        ]
    status = json.loads((tmp_path / "sweep.json").read_text())
    assert status["counts"]["done"] == 2 and status["runs"]["A_bptt"]["status"] == "done"


def test_resume_skips_finished_runs_and_retrains_unfinished(tmp_path, data):
    specs = S.expand_grid(_grid(lr=[1e-2, 3e-3]))
    first = S.run_sweep(specs, tmp_path, data, engine="local")
    assert first.counts()["done"] == 2
    done, killed = tmp_path / "A_bptt_lr0.01", tmp_path / "A_bptt_lr0.003"
    mtime = (done / "seed_00.safetensors").stat().st_mtime_ns
    # a kill mid-run: a checkpoint of epoch 2 and a run.json that did not reach the epochs asked
    run = json.loads((killed / "run.json").read_text())
    (killed / "run.json").write_text(json.dumps({**run, "epochs": 2}))
    (killed / "seed_07.json").write_text("{}")  # a stale file of the killed run (a run file)
    again = S.run_sweep(specs, tmp_path, data, engine="local")
    assert again.runs["A_bptt_lr0.01"]["status"] == "skipped"
    assert again.runs["A_bptt_lr0.003"]["status"] == "done"
    assert (done / "seed_00.safetensors").stat().st_mtime_ns == mtime
    assert json.loads((killed / "run.json").read_text())["epochs"] == EPOCHS
    assert not (killed / "seed_07.json").exists()  # trained again from scratch


def test_a_failing_run_is_reported_and_the_others_finish(tmp_path, data):
    r = runner.invoke(
        app,
        [
            "sweep",
            "-p",
            "A",
            "--seeds",
            "1",
            "--epochs",
            str(EPOCHS),
            "--lr",
            "1e-2,-1",
            "--data",
            data,
            "--out",
            str(tmp_path),
            "--engine",
            "local",
        ],
    )
    assert r.exit_code == 1
    assert "failed A_bptt_lr-1" in " ".join(r.output.split()) and "learning rate" in r.output
    status = json.loads((tmp_path / "sweep.json").read_text())
    assert status["runs"]["A_bptt_lr-1"]["status"] == "failed"
    assert "learning rate" in status["runs"]["A_bptt_lr-1"]["error"]
    assert status["runs"]["A_bptt_lr0.01"]["status"] == "done"


def test_engine_ray_without_ray_says_how_to_install(tmp_path, monkeypatch):
    monkeypatch.setattr(S, "ray_available", lambda: False)
    r = runner.invoke(app, ["sweep", "-p", "A", "--epochs", "2", "--out", str(tmp_path)])
    assert r.exit_code == 2
    assert "pip install 'cernet[sweep]'" in " ".join(r.output.split())


@pytest.fixture(scope="module")
def ray_sweep(tmp_path_factory, data):
    """One tiny sweep on a local Ray with 2 workers: two good runs and one that fails."""
    pytest.importorskip("ray")
    out = tmp_path_factory.mktemp("ray")
    specs = S.expand_grid(_grid(lr=[1e-2, 3e-3, -1.0]))
    return out, specs, S.run_sweep(specs, out, data, engine="ray", workers=2)


def test_ray_sweep_trains_and_reports_the_failure(ray_sweep):
    out, _, res = ray_sweep
    assert res.runs["A_bptt_lr0.01"]["status"] == "done" and res.runs["A_bptt_lr0.003"]["status"] == "done"
    assert res.runs["A_bptt_lr-1"]["status"] == "failed" and "learning rate" in res.runs["A_bptt_lr-1"]["error"]
    assert json.loads((out / "sweep.json").read_text())["counts"] == {
        "done": 2,
        "skipped": 0,
        "running": 0,
        "pending": 0,
        "failed": 1,
    }


def test_local_and_ray_give_the_same_run_folders(ray_sweep, tmp_path, data):
    out, specs, _ = ray_sweep
    S.run_sweep(specs, tmp_path, data, engine="local")
    for name in ("A_bptt_lr0.01", "A_bptt_lr0.003"):
        assert _files(out / name) == _files(tmp_path / name)
        for seed in ("seed_00.json", "seed_01.json"):
            a, b = (json.loads((d / name / seed).read_text()) for d in (out, tmp_path))
            assert a["loss_history"] == pytest.approx(b["loss_history"], rel=1e-5)
    assert not (tmp_path / "A_bptt_lr-1" / "run.json").exists()


def test_ray_resume_skips_what_finished(ray_sweep, data):
    out, specs, _ = ray_sweep
    res = S.run_sweep(specs, out, data, engine="ray", workers=2)
    assert res.runs["A_bptt_lr0.01"]["status"] == "skipped" and res.runs["A_bptt_lr-1"]["status"] == "failed"


def test_ctrl_c_stops_a_local_sweep_and_leaves_the_runs_pending(tmp_path, data, monkeypatch):
    calls = []

    def interrupted(config, folder, *a, **kw):
        calls.append(folder)
        return {"status": "failed", "error": "interrupted"}

    monkeypatch.setattr(S, "train_one", interrupted)
    with pytest.raises(KeyboardInterrupt):
        S.run_sweep(S.expand_grid(_grid(lr=[1e-2, 3e-3])), tmp_path, data, engine="local")
    assert len(calls) == 1  # the second run never started
    runs = json.loads((tmp_path / "sweep.json").read_text())["runs"]
    assert {r["status"] for r in runs.values()} == {"pending"}


def test_status_says_what_is_finished_in_flight_stopped_and_left(tmp_path, data):
    """`cernet sweep --status DIR`: every run's state from the folder alone, and the time left
    projected from the rates the finished runs measured."""
    from cernet_cli.files import output_lock
    from cernet_cli.training.loop import train

    out = tmp_path / "sw"
    r = runner.invoke(
        app,
        [
            "sweep",
            "--preset",
            "A",
            "--seeds",
            "2",
            "--epochs",
            str(EPOCHS),
            "--engine",
            "local",
            "--data",
            data,
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "sweep.json").read_text())
    for name, preset in (("D_bptt", "D"), ("E_bptt", "E")):  # two more runs of the same sweep, not trained yet
        doc["runs"][name] = {**doc["runs"]["A_bptt"], "name": name, "preset": preset, "status": "pending"}
    (out / "sweep.json").write_text(json.dumps(doc))
    # D stopped after 2 of its 4 epochs (its resume state is what a stop leaves), E never started
    (spec,) = S.expand_grid({"preset": "D", "seeds": 2, "epochs": EPOCHS})
    assert train(replace(spec.config, save_every=2), data, out=out / spec.name, progress=_stop_after(2)).interrupted
    st = S.sweep_status(out)
    state = {r["run"]: (r["state"], r["epoch"]) for r in st["runs"]}
    assert state == {"A_bptt": ("finished", EPOCHS), "D_bptt": ("stopped", 2), "E_bptt": ("left", 0)}
    assert st["counts"] == {"finished": 1, "in flight": 0, "stopped": 1, "left": 1, "failed": 0}
    rows = {r["run"]: r for r in st["runs"]}
    assert rows["A_bptt"]["left_s"] == 0 and rows["D_bptt"]["left_s"] > 0 and rows["E_bptt"]["left_s"] > 0
    assert st["left_s"] == pytest.approx(rows["D_bptt"]["left_s"] + rows["E_bptt"]["left_s"])
    with output_lock(out / "D_bptt" / S.LOCK, "run folder"):  # a process training there now
        assert {r["run"]: r["state"] for r in S.sweep_status(out)["runs"]}["D_bptt"] == "in flight"
    r = runner.invoke(app, ["sweep", "--status", str(out), "--json", str(tmp_path / "st.json")])
    assert r.exit_code == 0, r.output
    assert "1 finished, 0 in flight, 1 stopped, 1 not started, 0 failed" in " ".join(r.output.split())
    assert json.loads((tmp_path / "st.json").read_text())["counts"]["stopped"] == 1
    r = runner.invoke(app, ["sweep", "--status", str(tmp_path)])
    assert r.exit_code != 0 and "sweep.json" in r.output and "Traceback" not in r.output


def _stop_after(n: int):
    def progress(done, loss, best):
        if done >= n:
            raise KeyboardInterrupt

    return progress


def test_a_local_sweep_trains_each_run_on_the_free_cores(tmp_path, data, monkeypatch):
    """--engine local trains one run at a time: the thread policy gives it the free cores (the
    compiled kernel's seeds on both), where a Ray task keeps one (one task a core)."""
    from cernet_cli import compute
    from cernet_cli.model import kernels

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("CERNET_THREADS", raising=False)
    monkeypatch.setattr(compute, "cpu_count", lambda: 2)
    monkeypatch.setattr(compute, "free_cores", lambda: 2.0)
    try:
        res = S.run_sweep(S.expand_grid(_grid()), tmp_path, data, engine="local")
        assert res.counts()["done"] == 1 and kernels.member_threads() == 2
    finally:
        kernels.set_member_threads(1)


def test_a_sweep_of_fewer_presets_into_the_same_folder_keeps_listing_the_earlier_runs(tmp_path, data):
    """sweep.json lists every run of its folder: a second sweep of a subset (A,D then D) updates
    its own runs and keeps the others, so --status (and bench/paper_protocol.py) still sees them."""
    out = tmp_path / "sw"
    first = S.run_sweep(S.expand_grid(_grid(preset=["A", "D"], seeds=1, epochs=2)), out, data, engine="local")
    assert first.counts()["done"] == 2
    again = S.run_sweep(S.expand_grid(_grid(preset="D", seeds=1, epochs=3)), out, data, engine="local")
    assert set(again.runs) == {"D_bptt"} and again.runs["D_bptt"]["status"] == "done"  # D again (3 epochs)
    runs = json.loads((out / "sweep.json").read_text())["runs"]
    assert set(runs) == {"A_bptt", "D_bptt"} and runs["A_bptt"]["status"] == "done" and runs["D_bptt"]["epochs"] == 3
    st = S.sweep_status(out)
    assert {r["run"]: (r["state"], r["epochs"]) for r in st["runs"]} == {"A_bptt": ("finished", 2), "D_bptt": ("finished", 3)}
    r = runner.invoke(app, ["sweep", "--status", str(out)])
    assert r.exit_code == 0 and "2 finished" in " ".join(r.output.split()) and "A_bptt" in r.output, r.output
