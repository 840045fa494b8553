"""The simulated person's seed (issue 41, item 2): a recording made with the defaults gets takes no
other recording has, the seed it drew is kept in the file, and ``-o seed=S`` repeats a session."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from typer.testing import CliRunner

from cernet_cli.cli import app
from cernet_cli.data.dataset import load_dataset

STEPS = 15  # short takes: the test stays quick


def _record(out, *opts, backend="sim"):
    r = CliRunner().invoke(
        app, ["record", "--backend", backend, "--letters", "ab", "--steps", str(STEPS), "--out", str(out), *opts]
    )
    assert r.exit_code == 0, (r.output, r.exception)
    return load_dataset(out / "demonstrations.npz"), r.output


def _seed(ds) -> int:
    (session,) = ds.metadata["sessions"]
    return session["options"]["seed"]


def test_two_recordings_with_the_defaults_never_get_the_same_takes(tmp_path):
    # before: the seed option defaulted to 0, so every default recording was the same takes
    # (max difference 0.0), those of the built-in training file recorded the same way
    first, _ = _record(tmp_path / "one")
    second, _ = _record(tmp_path / "two")
    assert np.abs(first.trajectories - second.trajectories).max() > 1e-4
    assert _seed(first) != _seed(second)  # the seed each drew is in its file


def test_the_same_seed_given_twice_records_the_same_takes(tmp_path):
    first, out = _record(tmp_path / "one", "-o", "seed=12345")
    second, _ = _record(tmp_path / "two", "-o", "seed=12345")
    np.testing.assert_array_equal(first.trajectories, second.trajectories)
    assert _seed(first) == 12345
    assert "seed 12345" in out


def test_the_seed_a_default_recording_drew_repeats_it(tmp_path):
    first, out = _record(tmp_path / "one")
    seed = _seed(first)
    assert f"-o seed={seed}" in out  # the command says how to repeat it
    again, _ = _record(tmp_path / "two", "-o", f"seed={seed}")
    np.testing.assert_array_equal(first.trajectories, again.trajectories)


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="mujoco is not installed (pip install 'cernet[mujoco]')")
def test_the_physics_arm_person_gets_new_takes_by_default_and_repeats_a_seed(tmp_path):
    from cernet_backends.mujoco import MujocoBackend
    from cernet_cli.experiments.record import record
    from cernet_cli.robot.loop import session

    def takes(**opts):
        with session(MujocoBackend(**opts)) as b:
            return record(b, "a", steps=STEPS).dataset.trajectories

    assert np.abs(takes() - takes()).max() > 1e-4
    np.testing.assert_array_equal(takes(seed=9), takes(seed=9))
