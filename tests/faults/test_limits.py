"""Safety limits that cannot be switched off, and bound the measured tip too (issue 13, item 4)."""

import json
import shutil

import numpy as np
import pytest
from conftest import invoke, one_line_error

from cernet_cli.robot.backend import Backend, BackendError, Features
from cernet_cli.robot.loop import ControlLoop, SafetyStop
from cernet_cli.robot.safety import SafetyLimits, check_limits

pytestmark = pytest.mark.faults
F = Features(workspace=((0, 0, 0), (0.5, 0.5, 0.5)), envelope=((-1, -1, -1), (1, 1, 1)), max_step_limit=0.05)


@pytest.mark.parametrize(
    "ws, step, bound",
    [
        (((-np.inf,) * 3, (np.inf,) * 3), 0.03, "not finite"),
        (((-1e6,) * 3, (1e6,) * 3), 0.03, "hard envelope"),
        (((0, 0, 0), (0.5, 0.5, 0.5)), np.inf, "hard maximum 0.05"),
        (((0, 0, 0), (0.5, 0.5, 0.5)), 1e9, "hard maximum 0.05"),
        (((0, 0, 0), (0.5, 0.5, 0.5)), -1, "must be > 0"),
        (((0, 0, 0), (0.5, 0.5, 0.5)), np.nan, "must be > 0"),
        (((0.5, 0, 0), (0.5, 0.5, 0.5)), 0.03, "empty"),
    ],
)
def test_limits_are_checked_and_the_message_names_the_bound(ws, step, bound):
    with pytest.raises(ValueError, match=bound):
        check_limits(ws, step, F)
    with pytest.raises(ValueError):
        SafetyLimits.from_features(F, ws[0], ws[1], max_step=step)


def test_cli_max_step_inf_refused(model_dir, tmp_path):
    # before: --max-step inf and 1e9 were accepted
    for v in ("inf", "1e9"):
        line = one_line_error(
            invoke("generate", "--model", model_dir, "--letters", "a", "--max-step", v, "--out", tmp_path / "G")
        )
        assert "max_step" in line and "hard maximum" in line


class Drifting(Backend):
    """A robot whose real tip drifts upwards whatever it is told (a bad IK or calibration)."""

    name = "drifting"
    features = Features(workspace=((0, 0, 0), (0.5, 0.5, 0.5)), simulated=True)

    def connect(self):
        self.x = np.array([0.25, 0.25, 0.25])
        self.commands = 0

    def observe(self):
        return self.x.copy()

    def command(self, target):
        self.commands += 1
        self.x = self.x + [0, 0, 0.03]

    def close(self):
        pass


def test_measured_tip_leaving_the_box_stops_the_run():
    # before: only the command was bounded: the measured tip reached z = 0.45 m against a box top of 0.10 m
    with Drifting() as be:
        loop = ControlLoop(be)
        loop.observe()
        with pytest.raises(SafetyStop, match="left the workspace box"):
            for _ in range(50):
                loop.move([0.25, 0.25, 0.25])
                loop.observe()
        assert be.x[2] <= 0.5 + be.features.box_tolerance + 0.03 + 1e-9  # stopped within a tick


def test_recording_a_hand_moving_the_arm_out_is_not_stopped():
    """Only a loop that drives the arm is stopped: a person may move a compliant arm anywhere."""
    with Drifting() as be:
        loop = ControlLoop(be)
        seen = []
        for _ in range(20):
            be.x = be.x + [0, 0, 0.05]
            seen.append(loop.observe())
        assert len(seen) == 20 and be.commands == 0  # every tick observed, the arm never driven
        assert seen[-1][2] == pytest.approx(1.25)  # the hand took the tip 0.75 m above the box top (0.5 m)


def test_model_predicting_outside_the_workspace_is_refused_before_the_arm_moves(model_dir, tmp_path, monkeypatch):
    # before: a checkpoint whose scaler says +-1000 sent targets 1059 m out with 62 m jumps per tick
    from cernet_backends.sim import SimBackend

    bad = tmp_path / "bad"
    shutil.copytree(model_dir, bad)
    cfg = bad / "seed_00.json"
    meta = json.loads(cfg.read_text())
    meta["scaler"] = {"lo": -1000.0, "hi": 1000.0}
    cfg.write_text(json.dumps(meta))
    sent = []
    monkeypatch.setattr(SimBackend, "command", lambda self, t: sent.append(t))
    line = one_line_error(invoke("generate", "--model", bad, "--letters", "a", "--truth", "builtin", "--out", tmp_path / "G"))
    assert "outside the backend's workspace" in line and "Refusing to move" in line
    assert sent == []


def test_backend_error_is_a_backend_error():
    assert issubclass(SafetyStop, BackendError)
