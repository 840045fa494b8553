"""Each built-in backend's options as one typed config (``BackendConfig``), built and checked once;
the simulated world (arm and person) one module the simulated backends import by public names."""

import ast
import dataclasses
from pathlib import Path

import pytest

from cernet_cli.robot.backend import BackendConfig, BackendError
from cernet_cli.robot.registry import discover, is_builtin, make_backend

ROOT = Path(__file__).resolve().parents[1]
BUILTIN = ("sim", "mujoco", "reachy", "dynamixel")


def _classes():
    return {n: e.load() for n, e in discover().items() if is_builtin(e)}


@pytest.mark.parametrize("name", BUILTIN)
def test_a_built_in_backends_options_are_its_config_fields(name):
    cls = _classes()[name]
    assert issubclass(cls.config_type, BackendConfig) and cls.config_type.backend == name
    fields = dataclasses.fields(cls.config_type)
    assert [o.name for o in cls.options] == [f.name for f in fields]
    assert [o.default for o in cls.options] == [f.default for f in fields]


def test_the_config_is_typed_and_the_options_say_the_same():
    be = make_backend("sim", {"lag": 1, "ik_iters": 3.0, "seed": 7})
    assert be.config.lag == 1.0 and isinstance(be.config.lag, float)
    assert be.config.ik_iters == 3 and isinstance(be.config.ik_iters, int)
    assert be.opts == be.config.values() and be.opts["seed"] == 7
    assert isinstance(make_backend("sim").config.seed, int)  # unset: drawn once, kept in both


def test_a_config_is_checked_when_built_not_at_each_use():
    from cernet_backends.mujoco import MujocoConfig
    from cernet_backends.reachy.config import ReachyConfig

    with pytest.raises(BackendError, match=r"mujoco option timestep=1: must be <= 0.01"):
        MujocoConfig(timestep=1)
    with pytest.raises(BackendError, match="arm must be left or right"):
        ReachyConfig(arm="up")
    with pytest.raises(dataclasses.FrozenInstanceError):
        MujocoConfig().noise = 1.0


def test_an_emulated_dynamixel_port_is_in_config_and_opts():
    be = make_backend("dynamixel", {"emulate": True, "timeout_ms": 200.0, "release_s": 0.05})
    with be:
        assert be.config.port == be.opts["port"] != "/dev/ttyUSB0"


def _imports_of_private_names(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    yield f"{path.relative_to(ROOT)}: from {'.' * node.level}{node.module or ''} import {alias.name}"


def test_no_private_name_crosses_a_module_boundary_in_the_backends():
    files = [p for d in ("backends", "plugins") for p in sorted((ROOT / d).rglob("*.py")) if "__pycache__" not in p.parts]
    assert [hit for p in files for hit in _imports_of_private_names(p)] == []


def test_the_simulated_arm_and_person_are_one_module_of_public_names():
    import cernet_backends.mujoco.arm as physics
    import cernet_backends.sim_world as world
    from cernet_backends import simulated

    assert physics.home_q is world.home_q and simulated.Demonstrator is world.Demonstrator
    arm = world.SimArm(world.SimArmConfig(lag=0.0, seed=0))
    path = world.demonstrate([[0.3, 0.2, -0.3]] * 3, "none", seed=0, arm=arm)
    assert path.shape == (3, 3)
