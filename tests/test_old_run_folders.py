"""Run folders and sweeps written before the release rule was named "release" in its files (rule
"reference", its settings block "reference", its switch alpha_decay, its init "reference", sweep
folders <preset>_reference): read, resumed and listed in today's names."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from cernet_cli.cli import app
from cernet_cli.training import sweep as S
from cernet_cli.training.config import ReleaseConfig, TrainConfig, from_options
from cernet_cli.training.loop import train
from cernet_cli.training.runs import load_run

runner = CliRunner()


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.data.dataset import save_dataset

    return str(save_dataset(builtin_alphabet().select(["a", "b"]), tmp_path_factory.mktemp("d") / "ab.npz"))


def _old(doc):
    """A document in the names an older cernet wrote: what today's "release" was stored as."""
    if isinstance(doc, list):
        return [_old(v) for v in doc]
    if not isinstance(doc, dict):
        return doc
    out = {}
    for k, v in doc.items():
        if k in ("rule", "name", "init") and v == "release":
            v = "reference"
        k = {"release": "reference", "alpha_x_decay": "alpha_decay"}.get(k, k)
        out[k] = _old(v)
    return out


def _make_old(folder: Path) -> None:
    """Every JSON file of a run folder rewritten in the old names (run.json, resume.json, seed_NN.json)."""
    for p in folder.glob("*.json"):
        doc = _old(json.loads(p.read_text()))
        p.write_text(json.dumps(doc))
        text = p.read_text()
        assert '"release"' not in text and "alpha_x_decay" not in text, p


class Killed(Exception):
    pass


def _stop_at(epoch):
    def progress(done, loss, best):
        if done == epoch:
            raise Killed

    return progress


def _release(**kw) -> TrainConfig:
    return from_options("release", preset="A", seeds=1, threads=1, **kw)


def test_an_old_finished_release_run_reads_in_todays_names(tmp_path, data):
    out = tmp_path / "old"
    train(_release(epochs=2, alpha_x_decay=False, init="default"), data, out=out)
    _make_old(out)
    run = json.loads((out / "run.json").read_text())
    assert run["rule"] == "reference" and run["config"]["rule"] == {**run["config"]["rule"], "name": "reference"}
    assert run["config"]["rule"]["alpha_decay"] is False and run["config"]["rule"]["init"] == "default"
    r = load_run(out)
    assert r.rule == "release" and r.summary["rule"] == "release" and r.summary["release"]["alpha_x_decay"] is False
    back = TrainConfig.from_dict(run["config"])
    assert isinstance(back.rule, ReleaseConfig) and back.rule.alpha_x_decay is False and back.rule.init == "default"
    assert TrainConfig.from_dict({**run["config"], "rule": {**run["config"]["rule"], "init": "reference"}}).rule.init == "release"


def test_an_old_stopped_release_run_resumes_and_equals_the_uninterrupted_one(tmp_path, data):
    straight, out = tmp_path / "straight", tmp_path / "old"
    train(_release(epochs=6), data, out=straight)
    with pytest.raises(Killed):
        train(_release(epochs=6, save_every=2), data, out=out, progress=_stop_at(3))
    _make_old(out)
    assert json.loads((out / "resume.json").read_text())["settings"]["rule"] == "reference"
    r = runner.invoke(app, ["train", "--resume", "--out", str(out), "--threads", "1", "--no-calibrate"])
    assert r.exit_code == 0, r.output
    a, b = (json.loads((d / "run.json").read_text()) for d in (straight, out))
    assert b["resumed_from"] == 2 and b["epochs"] == 6 and b["config"]["rule"]["name"] == "release"
    assert [s["min_loss"] for s in a["seeds"]] == [s["min_loss"] for s in b["seeds"]]  # went on exactly


def test_an_old_sweep_folder_is_listed_and_a_sweep_goes_on_in_its_reference_folders(tmp_path, data):
    out = tmp_path / "sw"
    specs = S.expand_grid({"preset": "A", "rule": ["bptt", "release"], "seeds": 1, "epochs": 2})
    S.run_sweep(specs, out, data, engine="local")
    (out / "A_release").rename(out / "A_reference")  # as an older sweep named it
    _make_old(out / "A_reference")
    doc = json.loads((out / "sweep.json").read_text())
    doc["runs"] = {
        n.replace("A_release", "A_reference"): _old(r) | {"name": n.replace("release", "reference")}
        for n, r in doc["runs"].items()
    }
    (out / "sweep.json").write_text(json.dumps(doc))
    st = S.sweep_status(out)
    assert {r["run"]: (r["rule"], r["state"]) for r in st["runs"]} == {
        "A_bptt": ("bptt", "finished"),
        "A_reference": ("release", "finished"),
    }
    r = runner.invoke(app, ["sweep", "--status", str(out)])
    assert r.exit_code == 0 and "A_reference" in r.output and "2 finished" in " ".join(r.output.split()), r.output
    res = S.run_sweep(specs, out, data, engine="local")  # the same sweep again: both finished, in their folders
    assert {n: r["status"] for n, r in res.runs.items()} == {"A_bptt": "skipped", "A_reference": "skipped"}
    assert not (out / "A_release").exists()
    longer = S.run_sweep(S.expand_grid({"preset": "A", "rule": "release", "seeds": 1, "epochs": 3}), out, data, engine="local")
    assert longer.runs["A_reference"]["status"] == "done" and not (out / "A_release").exists()  # trained again in it
    assert json.loads((out / "A_reference" / "run.json").read_text())["epochs"] == 3
