"""Each thing in its home module: the file plumbing on the ground floor, the commit-at
decision and the latency percentiles in the library (the CLI only prints them)."""

from __future__ import annotations

import numpy as np
import pytest


def test_commit_steps_is_the_decision_early_decisions_makes():
    from cernet_cli.metrics.calibration import commit_steps, early_decisions

    top = np.array([[0.2, 0.5, 0.95, 0.99], [0.1, 0.2, 0.3, 0.4]])
    steps, reached = commit_steps(top, 0.9)
    assert steps.tolist() == [2, 3] and reached.tolist() == [True, False]  # never reached: the last step
    p = np.stack([top, top / 2], -1)  # (N, T, 2)
    assert early_decisions(p, np.array([0, 1]), 0.9)["step"] == [2, 3]
    (i,), (hit,) = commit_steps([0.1, 0.95], 0.9)
    assert i == 1 and hit


def test_latency_percentiles():
    from cernet_cli.metrics.calibration import latency_ms

    lat = latency_ms(np.arange(1, 101, dtype=float))
    assert lat["step_ms_p50"] == pytest.approx(50.5) and lat["step_ms_p99"] == pytest.approx(99.01)


def test_atomic_write_leaves_the_old_file_when_the_write_fails(tmp_path):
    from cernet_cli.files import atomic_write, regular_file

    f = tmp_path / "a.txt"
    f.write_text("old")

    def broken(tmp):
        open(tmp, "w").write("half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        atomic_write(f, broken)
    assert f.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    assert regular_file(f) == f
    with pytest.raises(ValueError, match="is a folder"):
        regular_file(tmp_path)


def test_one_json_writer_strict_atomic_and_optional(tmp_path):
    """files.write_json is the one JSON writer (the CLI's --json, evaluation.json, the benches)."""
    import json

    from cernet_cli.files import write_json

    assert write_json(None, {"a": 1}) is None  # an optional --json not given
    p = write_json(tmp_path / "new" / "x.json", {"a": float("nan"), "b": np.float32(1.5), "c": np.arange(2)})
    assert json.loads(p.read_text()) == {"a": None, "b": 1.5, "c": [0, 1]} and "NaN" not in p.read_text()
    p.write_text("old")
    with pytest.raises(TypeError):
        write_json(p, {"x": object()})
    assert p.read_text() == "old" and sorted(q.name for q in p.parent.iterdir()) == ["x.json"]
