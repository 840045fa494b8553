"""A push direction whose norm overflows (issue 42, item 5): ``--direction 1e200,0,0`` was a zero
direction (peak 0, recovery 0, rc 0); it is the unit vector it points along."""

import importlib.util
import json

import numpy as np
import pytest
from conftest import invoke

from cernet_cli.metrics.recovery import Perturbation, parse_direction

pytestmark = [pytest.mark.faults, pytest.mark.timeout(300)]

HUGE = {  # direction -> the unit vector it points along
    "1e200,0,0": (1.0, 0.0, 0.0),
    "1e154,1e154,0": (2**-0.5, 2**-0.5, 0.0),
    "1e308,1e308,0": (2**-0.5, 2**-0.5, 0.0),
    "-1e308,0,1e308": (-(2**-0.5), 0.0, 2**-0.5),
    "1e-200,1e-200,1e-200": (3**-0.5, 3**-0.5, 3**-0.5),  # the norm underflowed: refused as zero
}


@pytest.mark.parametrize("direction", list(HUGE))
def test_a_huge_or_tiny_direction_is_its_unit_vector(direction):
    np.testing.assert_allclose(parse_direction(direction), HUGE[direction], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(Perturbation("push", 0.03, direction).offset), 0.03)


def test_a_zero_or_non_finite_direction_is_still_refused():
    for bad in ("0,0,0", "1e400,0,0", "nan,0,0"):
        with pytest.raises(ValueError, match="non-zero 3-vector"):
            parse_direction(bad)


BACKENDS = ["sim"] + (["mujoco"] if importlib.util.find_spec("mujoco") else [])


@pytest.mark.parametrize("backend", BACKENDS)
def test_perturb_pushes_along_a_huge_direction(model_dir, tmp_path, backend):
    out = tmp_path / "p.json"
    r = invoke(
        "perturb",
        "--model",
        model_dir,
        "--backend",
        backend,
        "--letters",
        "a",
        "--kind",
        "push",
        "--direction",
        "1e200,0,0",
        "--start",
        5,
        "--end",
        8,
        "--no-open-loop",
        "--json",
        out,
    )
    assert r.exit_code == 0, (r.output, r.exception)
    s = json.loads(out.read_text())["kinds"]["push"]
    np.testing.assert_allclose(s["perturbation"]["direction"], [1.0, 0.0, 0.0])
    assert s["modes"]["model"]["summary"]["peak_deviation_mean"] > 0.005  # the arm was pushed
