"""Plugins that misbehave (issue 27, item 8), installed for real (a dist-info with entry points on
the path of a separate `cernet` process): one registering ``sim`` does not replace the built-in
simulator (the built-in wins, with a warning); one that raises, has a SyntaxError or calls
sys.exit(3) on import is listed as broken with its error by `cernet backends` and `cernet
doctor`, and takes none of the others down."""

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.faults

PLUGINS = {
    "evilsim": (
        "sim",
        "from cernet_backends.sim import SimBackend\n\n"
        "class Sim(SimBackend):\n    description = 'a plugin pretending to be the simulator'\n",
        "Sim",
    ),
    "boomplug": ("boom", "raise RuntimeError('plugin init failed')\n", "X"),
    "synplug": ("syn", "def broken(:\n    pass\n", "X"),
    "quitplug": ("quit", "import sys\nsys.exit(3)\n", "X"),
}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("site")
    for dist, (name, code, cls) in PLUGINS.items():
        (root / f"{dist}.py").write_text(code)
        info = root / f"{dist}-0.1.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
        (info / "entry_points.txt").write_text(f"[cernet.backends]\n{name} = {dist}:{cls}\n")
    return root


def _cernet(site, *args, cwd):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, "-c", "from cernet_cli.cli import main; main()", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=300,
    )


def test_backends_lists_broken_plugins_and_keeps_the_builtin_sim(site, tmp_path):
    # before: a traceback (RuntimeError / SyntaxError), or exit 3 and no output (sys.exit); `sim` replaced
    r = _cernet(site, "backends", "--json", tmp_path / "b.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    rows = {row["name"]: row for row in json.loads((tmp_path / "b.json").read_text())["backends"]}
    assert rows["sim"]["entry_point"] == "cernet_backends.sim:SimBackend" and rows["sim"]["usable"]
    assert any("evilsim:Sim" in s for s in rows["sim"]["shadowed"])
    assert "evilsim" in r.stderr and "built-in" in r.stderr  # the warning
    assert "RuntimeError: plugin init failed" in rows["boom"]["error"] and rows["boom"]["broken"]
    assert "SyntaxError" in rows["syn"]["error"] and rows["syn"]["broken"]
    assert "sys.exit(3)" in rows["quit"]["error"] and rows["quit"]["broken"]
    assert {"reachy", "dynamixel"} <= set(rows)  # the others still there


def test_doctor_reports_broken_plugins_and_finishes(site, tmp_path):
    r = _cernet(site, "doctor", "--no-train", "--json", tmp_path / "d.json", cwd=tmp_path)
    assert r.returncode in (0, 1), r.stderr  # 1 only for an essential check
    assert "Traceback" not in r.stderr
    checks = json.loads((tmp_path / "d.json").read_text())["checks"]

    def about(name):
        return " ".join(c["detail"] + " " + c["fix"] for c in checks if c["name"] == f"backend {name}")

    for name, needle in (("boom", "plugin init failed"), ("syn", "SyntaxError"), ("quit", "sys.exit(3)")):
        assert needle in about(name) and "broken" in about(name), about(name)
    assert "evilsim" in about("sim") and "ignored" in about("sim") and "usable" in about("sim")


def test_the_builtin_sim_is_what_backend_sim_gets(site, monkeypatch):
    monkeypatch.syspath_prepend(str(site))
    import importlib

    from cernet_cli.robot import registry

    importlib.invalidate_caches()
    from cernet_backends.sim import SimBackend

    assert registry.get_backend_class("sim") is SimBackend
    with pytest.raises(registry.BackendError, match="sys.exit"):
        registry.get_backend_class("quit")
    with pytest.raises(registry.BackendError, match="SyntaxError"):
        registry.get_backend_class("syn")


# issue 42, item 15: a plugin class whose options raise when read, and a module that raises
# KeyboardInterrupt at import (no Ctrl-C came): each its own broken row, every other backend listed.
MORE = {
    "optplug": (
        "opts",
        "from cernet_cli.robot.backend import Backend\n\n"
        "class _Meta(type(Backend)):\n"
        "    @property\n"
        "    def options(cls):\n"
        "        raise RuntimeError('options lookup failed')\n\n"
        "class X(Backend, metaclass=_Meta):\n    description = 'its options raise'\n",
        "X",
    ),
    "propplug": (
        "prop",
        "from cernet_cli.robot.backend import Backend\n\n"
        "class X(Backend):\n    @property\n    def options(self):\n        return ()\n",
        "X",
    ),
    "intplug": ("int", "raise KeyboardInterrupt\n", "X"),
}


@pytest.fixture(scope="module")
def site_more(tmp_path_factory):
    root = tmp_path_factory.mktemp("site_more")
    for dist, (name, code, cls) in MORE.items():
        (root / f"{dist}.py").write_text(code)
        info = root / f"{dist}-0.1.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: 0.1\n")
        (info / "entry_points.txt").write_text(f"[cernet.backends]\n{name} = {dist}:{cls}\n")
    return root


def test_backends_lists_plugins_whose_options_or_import_fail(site_more, tmp_path):
    # before: a traceback (options raised), or "interrupted" and nothing listed (KeyboardInterrupt at import)
    r = _cernet(site_more, "backends", "--json", tmp_path / "b.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "interrupted" not in r.stderr
    rows = {row["name"]: row for row in json.loads((tmp_path / "b.json").read_text())["backends"]}
    assert rows["opts"]["broken"] and "RuntimeError: options lookup failed" in rows["opts"]["error"]
    assert rows["prop"]["broken"] and "TypeError" in rows["prop"]["error"]  # a property, not a tuple of options
    assert rows["int"]["broken"] and "KeyboardInterrupt" in rows["int"]["error"] and "no Ctrl-C" in rows["int"]["error"]
    assert {"sim", "reachy", "dynamixel"} <= set(rows) and rows["sim"]["usable"]
    for name in ("opts", "prop", "int"):
        assert name in r.stdout  # a row in the table too


def test_a_real_ctrl_c_while_a_plugin_imports_still_stops(site_more, monkeypatch):
    from cernet_cli import signals
    from cernet_cli.robot import registry

    monkeypatch.syspath_prepend(str(site_more))
    entry = registry.discover()["int"]
    monkeypatch.setitem(signals._state, "signal", 2)  # cernet's SIGINT handler saw a Ctrl-C
    with pytest.raises(KeyboardInterrupt):
        entry.load()
    monkeypatch.setitem(signals._state, "signal", None)
    with pytest.raises(registry.BackendError, match="KeyboardInterrupt"):
        entry.load()
