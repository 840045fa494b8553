"""Rerun's analytics (issue 42, item 3): a run of cernet with --rerun leaves Rerun's analytics
off on a machine that never ran Rerun, and never turns on (or off) a setting the user made."""

import json
import subprocess
import sys

import pytest
from conftest import invoke

pytestmark = [pytest.mark.faults, pytest.mark.timeout(300)]


@pytest.fixture
def home(tmp_path, monkeypatch):
    h = tmp_path / "home"
    h.mkdir()
    monkeypatch.setenv("HOME", str(h))
    monkeypatch.delenv("XDG_CONFIG_HOME", raising=False)
    monkeypatch.delenv("CI", raising=False)
    return h


def _generate(model_dir, tmp_path):
    r = invoke(
        "generate", "--model", model_dir, "--letters", "a", "--out", tmp_path / "G", "--rerun", f"save:{tmp_path / 'g.rrd'}"
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "g.rrd").stat().st_size > 0


def test_a_run_with_rerun_leaves_analytics_off(model_dir, tmp_path, home):
    # before: ~/.config/rerun was left with analytics enabled (the viewer's first run enables it)
    _generate(model_dir, tmp_path)
    config = home / ".config" / "rerun" / "analytics.json"
    assert json.loads(config.read_text())["analytics_enabled"] is False
    events = home / ".local" / "share" / "rerun" / "analytics"
    assert not events.exists() or not any(events.iterdir())  # nothing recorded to send
    # and the viewer cernet's docs tell to run reads it so: Rerun's own report of its setting
    r = subprocess.run([sys.executable, "-m", "rerun_cli", "analytics", "config"], capture_output=True, text=True, timeout=60)
    assert '"analytics_enabled": false' in r.stdout, r.stdout + r.stderr


def test_the_users_own_setting_is_left_as_it_is(model_dir, tmp_path, home):
    config = home / ".config" / "rerun" / "analytics.json"
    config.parent.mkdir(parents=True)
    text = json.dumps({"analytics_enabled": True, "analytics_id": "0" * 32, "metadata": {}})
    config.write_text(text)  # `rerun analytics enable`: the user's choice
    _generate(model_dir, tmp_path)
    assert config.read_text() == text


def test_no_rerun_no_config(model_dir, tmp_path, home):
    r = invoke("generate", "--model", model_dir, "--letters", "a", "--out", tmp_path / "G")
    assert r.exit_code == 0, r.output
    assert not (home / ".config").exists()
