"""The live recognition session (experiments/live_session.py): the simulated person draws the letter
asked, every step reaches the hooks, the summary and live.npz hold the trial, the early decision is
the first step that reached P; `cernet infer` only parses and prints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from cernet_cli.experiments.live_session import LiveSession, commit, live_session, person_path
from cernet_cli.inference.config import InferConfig, StepResult

ROOT = Path(__file__).resolve().parents[1]


def _memory(T: int = 30):
    from cernet_cli.model.memory import MotorMemory
    from cernet_cli.model.network import CERNet, ModelConfig

    torch.manual_seed(0)
    net = CERNet(ModelConfig(nodes=[12], n_classes=3, alpha=[0.01], tau=[2.0])).double()
    return MotorMemory(net, {"classes": ["a", "b", "c"], "scaler": {"lo": -0.3, "hi": 0.3}, "steps": T})


def _step(t: int, p_top: float) -> StepResult:
    C = np.array([p_top, 1 - p_top])
    return StepResult(t, C, [0, 1], ["a", "b"], C, 0.1, None, 1.0)


def test_the_decision_is_the_first_step_that_reached_p():
    steps = [_step(0, 0.4), _step(1, 0.7), _step(2, 0.9)]
    assert commit(steps, 0.6) == {"threshold": 0.6, "step": 2, "earliness": 2 / 3, "label": "a", "p": 0.7, "reached": True}
    never = commit(steps, 0.95)
    assert never["step"] == 3 and never["reached"] is False and never["p"] == 0.9


def test_a_backend_without_a_simulated_person_draws_nothing():
    class Arm:
        class features:
            can_demonstrate = False

    assert person_path(_memory(), Arm(), LiveSession()) == (None, None)


def test_live_session_on_sim(tmp_path):
    from cernet_backends.sim import SimBackend

    mem, T = _memory(), 30
    letters, steps = [], []
    settings = LiveSession(
        InferConfig(velocity_weight=2.0, temperature=0.5),
        letter="b",
        person_draws="builtin",
        commit_at=0.5,
        out=tmp_path / "live",
        on_letter=lambda name, path: letters.append((name, np.asarray(path).shape)),
        on_step=lambda t, r: steps.append(t),
    )
    rec = live_session(mem, SimBackend(), settings)
    assert rec.letter == "b" and letters == [("b", (T, 3))]
    assert steps == list(range(T)) and len(rec.results) == T and rec.observed.shape == (T, 3)
    s = rec.summary
    assert s["backend"] == "sim" and s["steps"] == T and s["top1"] == rec.results[-1].top1 and len(s["top3"]) == 3
    assert s["method"] == "synthesis" and s["calibrated"] is False and s["temperature"] == 0.5
    assert s["commit"] == commit(rec.results, 0.5)
    json.dumps(s)  # what --json writes
    z = np.load(rec.wrote)
    assert rec.wrote == tmp_path / "live" / "live.npz"
    assert z["observed"].shape == (T, 3) and z["C_history"].shape == (T, 3) and z["step_ms"].shape == (T,)
    assert np.allclose(z["observed"], rec.observed) and list(z["classes"]) == ["a", "b", "c"]


def test_the_infer_command_runs_no_live_loop_itself():
    """CONTRIBUTING: a command parses and prints; the loop and live.npz are the experiment's."""
    src = (ROOT / "cernet_cli" / "cli" / "infer.py").read_text()
    for name in ("recognise_live", "write_npz", "robot.loop import session", "latency_ms"):
        assert name not in src, name


def test_a_missing_training_data_names_the_option_to_pass():
    import pytest

    from cernet_cli.data.dataset import DatasetError
    from cernet_cli.experiments.recognise import person_draws

    with pytest.raises(DatasetError, match="pass --person-draws PATH"):
        person_draws(_memory(), "auto")  # a model with no stored training data
    assert person_draws(_memory(), "builtin").classes[:3] == ["a", "b", "c"]
