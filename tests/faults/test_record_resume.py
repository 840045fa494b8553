"""Resuming a recording on another robot, frame or rate (issue 42, item 6): a dt 0.1 dynamixel file
resumed by `record --backend sim` was relabelled dt 0.05 / sim, a sim file resumed on mujoco mixed
both in one file.  Each is refused with one line naming both, and the file is left as it was."""

import importlib.util

import numpy as np
import pytest
from conftest import invoke, one_line_error

from cernet_cli.data.dataset import Dataset, DatasetError, load_dataset, save_dataset

pytestmark = [pytest.mark.faults, pytest.mark.timeout(300)]

STEPS = 12


def _file(path, dt=0.05, **meta):
    t = np.linspace(0, 1, STEPS)[:, None]
    traj = np.array([0.3, 0.2, -0.4]) + np.hstack([0.05 * t, 0.02 * np.sin(5 * t), 0 * t])
    save_dataset(Dataset(traj[None], ["a"], dt, meta), path)
    return path.read_bytes()


def _record(path, backend="sim"):
    return invoke("record", "--backend", backend, "--letters", "ab", "--steps", STEPS, "--out", path)


def test_another_robots_file_at_another_rate_is_not_relabelled(tmp_path):
    path = tmp_path / "dyn.npz"
    before = _file(path, dt=0.1, robot="dynamixel")
    line = one_line_error(_record(path))
    assert "'dynamixel'" in line and "'sim'" in line and "dt 0.1 s" in line and "dt 0.05 s" in line
    assert "--fresh" in line
    assert path.read_bytes() == before  # not a byte changed


def test_a_frame_that_differs_is_refused(tmp_path):
    path = tmp_path / "base.npz"
    before = _file(path, robot="sim", frame="base_link")
    line = one_line_error(_record(path))
    assert "'base_link'" in line and "'torso'" in line and "frame differs" in line
    assert path.read_bytes() == before


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="mujoco is not installed")
def test_a_sim_recording_is_not_resumed_on_mujoco(tmp_path):
    out = tmp_path / "rec"
    assert _record(out).exit_code == 0
    path = out / "demonstrations.npz"
    before = path.read_bytes()
    line = one_line_error(_record(out, "mujoco"))
    assert "robot 'sim'" in line and "robot 'mujoco'" in line and "robot differs" in line
    assert path.read_bytes() == before
    assert _record(out, "sim").exit_code == 0  # the same backend resumes it as before


def test_the_api_refuses_too_and_fresh_replaces(tmp_path):
    from cernet_backends.sim import SimBackend
    from cernet_cli.experiments.record import record
    from cernet_cli.robot.loop import session

    path = tmp_path / "dyn.npz"
    _file(path, dt=0.1, robot="dynamixel")
    with session(SimBackend()) as b, pytest.raises(DatasetError, match="'dynamixel'"):
        record(b, "a", steps=STEPS, out=path)
    r = invoke("record", "--backend", "sim", "--letters", "a", "--steps", STEPS, "--out", path, "--fresh")
    assert r.exit_code == 0, r.output
    ds = load_dataset(path)
    assert ds.metadata["robot"] == "sim" and ds.dt == pytest.approx(0.05) and len(ds) == 1


def test_a_file_from_elsewhere_without_a_robot_resumes(tmp_path):
    path = tmp_path / "plain.npz"
    _file(path)  # no robot named: nothing to mix up (dt and frame match)
    assert _record(path).exit_code == 0
    assert load_dataset(path).labels == ["a", "b"]
