"""A sweep grid too large to run (issue 42, item 11): refused up front with its size, before a
single run's config is built."""

import pytest
from conftest import invoke, one_line_error

pytestmark = [pytest.mark.faults, pytest.mark.timeout(120)]


def _values(n, first=1e-4, step=1e-6):
    return ",".join(f"{first + i * step:.7g}" for i in range(n))


def test_a_grid_of_six_million_runs_is_refused_with_its_size(tmp_path):
    # before: 6 presets x 1,000 rates x 1,000 epoch values printed nothing and did not end in 500 s
    r = invoke(
        "sweep",
        "--preset", "A,B,C,D,E,F",
        "--lr", _values(1000),
        "--epochs", ",".join(str(10 + i) for i in range(1000)),
        "--engine", "local",
        "--out", tmp_path / "S",
    )  # fmt: skip
    line = one_line_error(r)
    assert "6,000,000 runs" in line and "10,000" in line
    assert "6 preset" in line and "1,000 lr" in line and "1,000 epochs" in line
    assert not (tmp_path / "S").exists()


def test_the_size_counts_only_the_axes_of_each_rule():
    from cernet_cli.training.sweep import MAX_RUNS, expand_grid, grid_size

    # lr is an option of bptt only: release runs do not multiply by it
    axes = {"preset": ["A"], "rule": ["bptt", "release"], "lr": [1e-3, 2e-3, 3e-3]}
    assert grid_size(axes) == 3 + 1 == len(expand_grid(axes))
    # release with many rates is one run, well under the cap
    assert len(expand_grid({"preset": "A", "rule": "release", "lr": [1e-4 + i * 1e-7 for i in range(MAX_RUNS + 1)]})) == 1


def test_a_grid_at_the_cap_is_not_refused_for_its_size(monkeypatch):
    from cernet_cli.training import sweep

    monkeypatch.setattr(sweep, "MAX_RUNS", 4)
    assert len(sweep.expand_grid({"preset": ["A", "B"], "lr": [1e-3, 2e-3]})) == 4
    with pytest.raises(sweep.ConfigError, match="5 runs"):
        sweep.expand_grid({"preset": ["A"], "lr": [1e-3, 2e-3, 3e-3, 4e-3, 5e-3]})
