"""Backend options at their bounds, and the IK solver failing (issue 42, item 14): ``-o
seed=99999999999999999999`` on mujoco was a ``TypeError: ufunc 'isfinite'`` traceback, a URDF
joint origin of 1e9 a PlaCo ``QPError`` traceback.  Every option is bounded and checked in one
line; a solver failure is one line naming the model and the step."""

import importlib.util

import numpy as np
import pytest
from conftest import invoke, one_line_error

from cernet_cli.robot.backend import SEED_MAX, Backend, BackendError, Option
from cernet_cli.robot.registry import discover, is_builtin

pytestmark = [pytest.mark.faults, pytest.mark.timeout(300)]

SIMULATED = ["sim"] + (["mujoco"] if importlib.util.find_spec("mujoco") else [])


def _builtin_classes():
    return {n: e.load() for n, e in discover().items() if is_builtin(e)}


def test_every_number_option_of_a_built_in_backend_has_both_bounds():
    classes = _builtin_classes()
    assert {"sim", "mujoco", "reachy", "dynamixel"} <= set(classes)
    for name, cls in classes.items():
        for o in cls.options:
            if isinstance(o.default, (int, float)) and not isinstance(o.default, bool) or o.min is not None:
                assert o.min is not None and o.max is not None, f"{name} option {o.name} has no bound"


@pytest.mark.parametrize("backend", SIMULATED)
@pytest.mark.parametrize("seed", ["99999999999999999999", str(SEED_MAX + 1), "-1", "1.5", "1e400", "abc"])
def test_a_seed_numpy_cannot_take_is_one_line(tmp_path, backend, seed):
    line = one_line_error(invoke("record", "--backend", backend, "--letters", "a", "--out", tmp_path, "-o", f"seed={seed}"))
    assert f"seed={seed}" in line or "seed=" in line
    assert "must be" in line
    assert not any(tmp_path.iterdir())  # refused before anything is written


@pytest.mark.parametrize("backend", SIMULATED)
def test_the_largest_seed_works(backend):
    from cernet_cli.robot.registry import make_backend

    assert make_backend(backend, {"seed": SEED_MAX}).opts["seed"] == SEED_MAX


class _Unbounded(Backend):
    name = "unbounded"
    options = (Option("count", 3, "an int option with no bound"), Option("gain", 1.0), Option("where", "here"))

    def connect(self): ...
    def observe(self): ...
    def command(self, target): ...
    def close(self): ...


@pytest.mark.parametrize(
    "opts, why",
    [
        ({"count": 10**30}, "within"),
        ({"gain": float("inf")}, "finite"),
        ({"gain": -(10.0**300)}, "within"),
        ({"where": True}, "text"),
        ({"count": "many"}, "number"),
    ],
)
def test_an_option_with_no_bound_of_its_own_is_still_bounded(opts, why):
    with pytest.raises(BackendError, match=why):
        _Unbounded(**opts)


def test_a_number_given_for_a_text_option_is_its_text():
    assert _Unbounded(where=5).opts["where"] == "5"


def test_a_number_given_as_a_urdf_path_is_one_line(tmp_path):
    line = one_line_error(invoke("record", "--backend", "sim", "--letters", "a", "--out", tmp_path, "-o", "urdf=5"))
    assert "5" in line and "URDF" in line


def _far_urdf(tmp_path):
    """The built-in arm with its first joint's origin moved 1e9 m away."""
    from cernet_backends.reachy2021 import URDF

    text = URDF.read_text()
    at = text.index("<origin", text.index("<joint"))
    start = text.index('xyz="', at) + len('xyz="')
    path = tmp_path / "far.urdf"
    path.write_text(text[:start] + "1e9 0 0" + text[text.index('"', start) :])
    return path


@pytest.mark.parametrize("backend", SIMULATED)
def test_a_far_joint_origin_is_one_line_naming_the_model(model_dir, tmp_path, backend):
    urdf = _far_urdf(tmp_path)
    r = invoke(
        "generate", "--model", model_dir, "--letters", "a", "--backend", backend, "-o", f"urdf={urdf}", "--out", tmp_path / "g"
    )
    line = one_line_error(r)
    assert "far.urdf" in line and "IK" in line and "home pose" in line


class _Failing:
    """A PlaCo solver whose QP has become infeasible."""

    def solve(self, *_):
        raise RuntimeError("QPError: Problem: Infeasible QP (check your hard inequality constraints)")


def test_an_ik_failure_during_a_run_names_the_model_and_the_control_step():
    from cernet_backends.sim import SimBackend

    with SimBackend() as b:
        for _ in range(3):
            b.command(b.observe())
            b.tick()
        b.arm.kin.solver = _Failing()
        with pytest.raises(BackendError) as e:
            b.command(b.observe() + np.array([0.01, 0, 0]))
    msg = str(e.value)
    assert "reachy2021_left_arm.urdf" in msg and "at control step 3" in msg and "Infeasible QP" in msg
    assert "\n" not in msg
