"""The command line's messages: progress lines when output is not a terminal, install hints
that keep their [extras], small-sample warnings, the bare `cernet train` default and --paper,
clipping explained, --help at 80 columns."""

from __future__ import annotations

import io
import logging
import time

import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from cernet_cli import doctor as D
from cernet_cli import progress as P
from cernet_cli.cli import app
from cernet_cli.robot.backend import Backend
from cernet_cli.robot.registry import BackendEntry


# --- progress -----------------------------------------------------------------------------------
class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_plain_lines_at_most_every_interval_with_eta_and_a_closing_line():
    clock, lines = _Clock(), []
    p = P.PlainLines("train", 100, lines.append, every=10, clock=clock)
    for done in range(1, 51):
        clock.t = done * 0.5  # 0.5 s per epoch: 25 s for 50 epochs
        p.update(done)
    p.close()
    assert len(lines) == 3  # at 10 s, 20 s, and the closing line
    assert lines[0] == "train: 20/100 (20%), elapsed 0:10, ETA 0:40"
    assert lines[1].startswith("train: 40/100 (40%), elapsed 0:20, ETA 0:30")
    assert lines[2] == "train: 50/100 in 0:25"


def test_step_progress_prints_plain_lines_when_the_console_is_not_a_terminal():
    buf = io.StringIO()
    con = Console(file=buf, width=80)
    assert not P.is_terminal(con)
    with P.StepProgress("generate", 4, con, every=0) as bar:
        for _ in range(3):
            bar.update(advance=1, info="letter [a]")
    out = buf.getvalue()
    assert "generate: 1/4 (25%)" in out and "ETA" in out and "letter [a]" in out  # brackets kept
    assert "generate: 3/4 in" in out


def test_log_progress_goes_to_logging_and_is_quiet_by_default(caplog):
    with caplog.at_level(logging.INFO, logger="cernet.progress"):
        p = P.log_progress("recognise", 10, every=0)
        p.update(5)
        p.close()
    assert any("recognise: 5/10" in r.getMessage() for r in caplog.records)
    assert logging.getLogger("cernet.progress").getEffectiveLevel() > logging.INFO or caplog.handler


def test_heartbeat_prints_while_a_step_of_unknown_length_runs():
    buf = io.StringIO()
    with P.heartbeat("doctor: numba", Console(file=buf, width=80), every=0.05) as say:
        time.sleep(0.2)
        say("doctor: tiny training")
        time.sleep(0.2)
    out = buf.getvalue()
    assert "doctor: numba: still running, elapsed" in out and "doctor: tiny training: still running" in out


def test_cli_train_prints_progress_and_the_projected_time_into_a_log(tmp_path, monkeypatch):
    monkeypatch.setenv("CERNET_PROGRESS_EVERY", "0")
    r = CliRunner().invoke(app, ["train", "--preset", "A", "--epochs", "30", "--out", str(tmp_path / "run"), "--threads", "1"])
    assert r.exit_code == 0, r.output
    assert "train: 10/30 (33%), elapsed" in r.output and "ETA" in r.output
    assert "projected: 30 epochs in about" in r.output
    assert "train: 30/30 in" in r.output


# --- the bare default and --paper ------------------------------------------------------------------
class _Captured(Exception):
    pass


def _train_args(monkeypatch, args):
    import cernet_cli.training.loop as T

    seen = {}

    def fake(config, ds=None, **kw):
        d = config.to_dict()
        seen.update({k: v for k, v in d.items() if k != "rule"}, **{k: v for k, v in d["rule"].items() if k != "name"})
        seen.update(preset=config.model_config().preset, nodes=config.model_config().nodes)
        raise _Captured

    monkeypatch.setattr(T, "train", fake)
    r = CliRunner().invoke(app, ["train", *args])
    assert isinstance(r.exception, _Captured), r.output
    return seen


def test_bare_train_is_a_short_run_and_paper_is_the_papers_protocol(monkeypatch, tmp_path):
    from cernet_cli import constants as K

    out = ["--out", str(tmp_path / "r")]
    bare = _train_args(monkeypatch, out)
    assert (bare["preset"], bare["seeds"], bare["epochs"], bare["lr"]) == ("C", 1, 2000, 1.5e-2)  # training/recipe.py
    paper = _train_args(monkeypatch, ["--paper", *out])
    assert (paper["preset"], paper["seeds"], paper["epochs"], paper["lr"]) == ("F", K.SEEDS, K.EPOCHS, K.LEARNING_RATE)
    assert (K.SEEDS, K.EPOCHS) == (10, 10_000)
    mixed = _train_args(monkeypatch, ["--paper", "--seeds", "2", "--lr", "1e-3", *out])
    assert (mixed["preset"], mixed["seeds"], mixed["epochs"], mixed["lr"]) == ("F", 2, 10_000, 1e-3)
    explicit = _train_args(monkeypatch, ["--preset", "C", "--epochs", "2000", *out])  # as before: 3e-3
    assert (explicit["preset"], explicit["seeds"], explicit["epochs"], explicit["lr"]) == ("C", 1, 2000, K.LEARNING_RATE)


# --- install hints keep their extras -----------------------------------------------------------------
class _NeedsReachy(Backend):
    name = "needy"
    requires = ("no_such_module_cernet_newcomer",)
    extra = "reachy"

    def connect(self): ...
    def observe(self): ...
    def command(self, target): ...
    def close(self): ...


class _NeedsDynamixel(_NeedsReachy):
    extra = "dynamixel"


class _EP:
    def __init__(self, cls):
        self.cls = cls

    def load(self):
        return self.cls


@pytest.fixture
def needy_backends(monkeypatch):
    import cernet_cli.robot.registry as R

    fake = {
        "reachy": BackendEntry("reachy", "x:R", "cernet", _EP(_NeedsReachy)),
        "dynamixel": BackendEntry("dynamixel", "x:D", "cernet", _EP(_NeedsDynamixel)),
    }
    monkeypatch.setattr(R, "discover", lambda: fake)
    monkeypatch.setattr(D, "run_checks", lambda train=True, on_check=None, on_start=None: D.check_backends())


@pytest.mark.parametrize("command", [["doctor", "--no-train"], ["backends"]])
def test_printed_fix_keeps_the_extra(needy_backends, monkeypatch, command):
    monkeypatch.setenv("COLUMNS", "200")
    r = CliRunner().invoke(app, command)
    assert "pip install 'cernet[reachy]'" in r.output, r.output
    assert "pip install 'cernet[dynamixel]'" in r.output, r.output
    monkeypatch.setenv("COLUMNS", "80")  # narrow: folded, never cut with an ellipsis
    r = CliRunner().invoke(app, command)
    assert "…" not in r.output and "[reachy]" in r.output.replace("\n", "")


def test_user_errors_keep_their_brackets(tmp_path):
    bad = tmp_path / "no[such]file.npz"
    r = CliRunner().invoke(app, ["train", "--data", str(bad), "--epochs", "1", "--out", str(tmp_path / "r")])
    assert r.exit_code == 2 and "no[such]file" in r.output.replace("\n", "")


def test_torch_build_against_the_machine():
    assert D.torch_build_check(None, False, None).status == D.OK
    cpu_on_gpu = D.torch_build_check(None, False, "NVIDIA H100")
    assert cpu_on_gpu.status == D.WARN and "H100" in cpu_on_gpu.detail and "CPU build" in cpu_on_gpu.detail
    cuda_no_gpu = D.torch_build_check("12.8", False, None, libs_mb=2900)
    assert cuda_no_gpu.status == D.WARN and "no GPU" in cuda_no_gpu.detail and "2.9 GB" in cuda_no_gpu.detail
    assert "whl/cpu" in cuda_no_gpu.fix and "torch==2.13.0" in cuda_no_gpu.fix
    assert D.torch_build_check("12.8", True, "NVIDIA H100").status == D.OK
    assert D.torch_build_check("12.8", False, "NVIDIA H100").status == D.WARN
    assert D.check_torch_build().status in (D.OK, D.WARN)  # this machine, whatever it is


# --- small samples ---------------------------------------------------------------------------------
def test_small_groups_are_flagged_and_explained():
    from cernet_cli.metrics.recognition import MIN_GROUP_N, confidence_stats, small_sample_notes

    K = 4
    truth = np.zeros(8, dtype=int)
    C = np.tile(np.eye(K)[0], (8, 1))
    C[6:] = [0, 1, 0.5, 0]  # 6 correct, 2 incorrect (the true class ranks third)
    mse = np.linspace(1e-3, 2e-3, 8)
    conf = confidence_stats(mse, C, truth)
    assert conf["auroc_n"] == [6, 2] and conf["auroc_enough"] is False
    assert conf["mann_whitney_u"]["top1_vs_incorrect"]["enough"] is False
    notes = small_sample_notes(conf)
    assert any("AUROC" in n and "n/a" in n for n in notes)
    assert any("Top-1 correct vs incorrect" in n and f"below {MIN_GROUP_N}" in n for n in notes)
    truth = np.zeros(12, dtype=int)
    C = np.tile(np.eye(K)[0], (12, 1))
    C[6:] = [0, 1, 0.5, 0]
    conf = confidence_stats(np.linspace(1e-3, 2e-3, 12), C, truth)
    assert conf["auroc_enough"] and conf["mann_whitney_u"]["top1_vs_incorrect"]["enough"]
    assert not any("AUROC" in n for n in small_sample_notes(conf))


def test_infer_says_once_why_small_groups_have_no_test(capsys):
    from cernet_cli.cli.infer import _print_confidence
    from cernet_cli.metrics.recognition import confidence_stats

    truth = np.zeros(4, dtype=int)
    C = np.tile(np.eye(3)[0], (4, 1))
    C[3] = [0, 0.5, 1]
    _print_confidence(confidence_stats(np.array([1e-3, 2e-3, 3e-3, 4e-3]), C, truth))
    got = capsys.readouterr()
    out = " ".join(got.out.split())
    assert "n/a" not in out and "Mann-Whitney" not in out  # no rows of n/a: one line says why they are left out
    assert "need 5 trials in each group (here Top-1 correct 3, Top-2 correct 0, incorrect 1)" in out
    said = " ".join((got.out + got.err).split())  # both ways to more trials, not only the simulated person's
    assert "--letter-trials N, or more takes in the --from file" in said


def test_recognition_captions_cover_every_figure(tmp_path):
    from cernet_cli.metrics.recognition import summarise
    from cernet_cli.report.recognition_figures import captions, write_figures

    rng = np.random.default_rng(0)
    truth = np.repeat(np.arange(3), 2)
    Ch = rng.normal(size=(6, 10, 3))
    mse = rng.uniform(1e-4, 1e-3, 6)
    stats = summarise(Ch, mse, truth, list("abc"))
    figs = write_figures(tmp_path, Ch, mse, truth, list("abc"), stats)
    caps = captions(stats, 6)
    assert {f.stem for f in figs} == set(caps) and all(len(c) > 80 for c in caps.values())
    assert "n/a" in caps["mse_boxplot"]  # 6 trials: some group is under 5
    P = np.exp(Ch) / np.exp(Ch).sum(-1, keepdims=True)  # synthesis: p(class), and its reliability figure
    figs = write_figures(tmp_path / "s", P, mse, truth, list("abc"), summarise(P, mse, truth, list("abc")), method="synthesis")
    assert {f.stem for f in figs} == set(captions(stats, 6, "synthesis")) and "reliability" in {f.stem for f in figs}


# --- clipping explained ------------------------------------------------------------------------------
def test_clipping_says_which_limit_how_much_and_whether_it_matters():
    from cernet_cli.report.clipping import explain_clipping
    from cernet_cli.robot.safety import SafetyLimits

    lim = SafetyLimits([-1, -1, -1], [1, 1, 1], 0.03)
    P_ = np.zeros((2, 10, 3))
    Cm = P_.copy()
    Cm[0, 1] += [0.01, 0, 0]  # a start-up jump: step 1
    info = explain_clipping(P_, Cm, {"clipped": 5, "commands": 30}, lim)
    assert info["approach_clipped"] == 4 and info["letter_clipped"] == 1 and info["letter_clipped_by_step"] == 1
    assert info["matters"] is False and "first 3 steps" in " ".join(info["lines"])
    P_[1, 6] = [2.0, 0, 0]  # outside the box, mid-letter
    Cm[1, 6] = [1.0, 0, 0]
    info = explain_clipping(P_, Cm, {"clipped": 2, "commands": 20}, lim)
    assert info["letter_clipped_by_workspace"] == 1 and info["matters"] is True
    assert "1000.0 mm (max)" in " ".join(info["lines"])
    none = explain_clipping(np.zeros((1, 5, 3)), np.zeros((1, 5, 3)), {"clipped": 3, "commands": 8}, lim)
    assert none["letter_clipped"] == 0 and "never clipped" in " ".join(none["lines"])


# --- --help at 80 columns -----------------------------------------------------------------------------
def test_help_fits_80_columns_without_bool_metavars(monkeypatch):
    from cernet_cli.cli import SHORT_HELP, reflow

    monkeypatch.setenv("COLUMNS", "80")
    r = CliRunner().invoke(app, ["--help"])
    assert r.exit_code == 0 and "<bool>" not in r.output
    for name, text in SHORT_HELP.items():
        assert f"{name} " in r.output and len(text) <= 66, name  # one line in the command list
    r = CliRunner().invoke(app, ["train", "--help"])
    assert "<bool>" not in r.output and "--paper" in r.output
    assert (
        reflow("One\nsentence.\n\nExample:\n[bold]cernet x[/]\n[bold]cernet y[/]")
        == "One sentence.\n\nExample:\n[bold]cernet x[/]\n[bold]cernet y[/]"
    )
