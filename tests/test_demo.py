"""A smoke test of the whole pipeline: `cernet demo` on a few letters, tiny training."""

import json

from typer.testing import CliRunner

from cernet_cli.cli import app


def test_demo_writes_one_report_folder(tmp_path):
    out = tmp_path / "demo"
    r = CliRunner().invoke(
        app,
        [
            "demo",
            "--epochs",
            "40",
            "--letters",
            "bek",
            "--letter-trials",
            "1",
            "--out",
            str(out),
            "--json",
            str(tmp_path / "s.json"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "report:" in r.output
    s = json.loads((tmp_path / "s.json").read_text())
    assert set(s["generate"]["dtw"]["per_letter"]) == set("bek")
    assert 0 <= s["infer"]["top1"] <= s["infer"]["top2"] <= 1 and s["infer"]["trials"] == 3
    assert s["train"]["epochs"] == 40 and (out / "model" / "seed_00.safetensors").exists()
    # the disturbance is a push, on the physics body where it is installed, that visibly moves the path
    pert = s["perturb"]
    assert pert["perturbation"]["kind"] == "push" and pert["backend"] in ("mujoco", "sim")
    assert pert["closed_loop"]["summary"]["peak_deviation_mean"] > 0.01, pert  # > 1 cm of a 3 cm push
    md = (out / "report.md").read_text()
    for fig in ("generated.png", "perturbation.png", "recognition/confusion.png"):
        assert f"({fig})" in md and (out / fig).stat().st_size > 1000
    assert (out / "demo.rrd").stat().st_size > 0 and (out / "summary.json").exists()
    # the demo recognises as `cernet infer` does (synthesis, calibrated on its training letters) and says so
    assert s["infer"]["method"] == "synthesis" and s["infer"]["calibrated"] is True
    assert (out / "model" / "seed_00.recognition.json").exists()
    assert "recognition by synthesis" in md and "calibrated on the training data" in md
    assert "updated by past reconstruction" not in md


def test_demo_calibrates_before_the_recognition_bar_starts(tmp_path, monkeypatch):
    """The calibration (~13 s for 26 letters) is its own step: inside the steps' bar it made the
    first step's ETA read 20 minutes for a recognition of a few seconds."""
    import cernet_cli.progress as P
    from cernet_cli.inference import calibration as Cal

    order, real_fit, real_steps = [], Cal.find_calibration, P.Reporter.steps

    def fit(*a, **kw):
        order.append("calibrate")
        return real_fit(*a, **kw)

    def steps(self, label, *a, **kw):
        order.append(label)
        return real_steps(self, label, *a, **kw)

    monkeypatch.setattr(Cal, "find_calibration", fit)
    monkeypatch.setattr(P.Reporter, "steps", steps)
    args = ["demo", "--epochs", "20", "--letters", "bk", "--letter-trials", "1", "--out", str(tmp_path / "d")]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "calibrate" in order and order.index("calibrate") < order.index("recognise")
    assert order.count("calibrate") == 1  # found once, not fitted again inside recognise


def test_demo_rejects_unknown_letters(tmp_path):
    r = CliRunner().invoke(app, ["demo", "--letters", "a!", "--epochs", "2", "--out", str(tmp_path / "d")])
    assert r.exit_code == 2 and "unknown class" in r.output
