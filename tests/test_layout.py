"""The house rules of the package layout (CONTRIBUTING.md), checked on the source itself."""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "cernet_cli"
HEAVY = ("torch", "pinocchio", "placo", "rerun", "numba", "scipy", "matplotlib", "dtaidistance", "ray")
# the compiled numba kernel is one long function on purpose (numba compiles one body)
LONG_OK = {("model/kernels.py", "_numba_fn"), ("model/kernels.py", "window")}


def _modules():
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


def test_the_core_imports_no_specific_backend():
    bad = [f"{p.relative_to(ROOT)} imports {m}" for p in _modules() for m in _imports(ast.parse(p.read_text()))
           if m == "cernet_backends" or m.startswith("cernet_backends.")]
    assert bad == []


def test_importing_the_cli_imports_no_heavy_library():
    code = ("import sys, json; import cernet_cli.cli; "
            f"print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_importing_the_package_is_light_and_the_api_resolves():
    code = ("import sys, json; import cernet_cli as c; light = 'torch' not in sys.modules; "
            "names = [n for n in c.__all__ if n != '__version__']; [getattr(c, n) for n in names]; "
            "print(json.dumps([light, len(names)]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    light, n = json.loads(out.stdout.strip().splitlines()[-1])
    assert light and n > 20


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PKG)))
def test_no_function_over_80_lines(path):
    long = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.lineno + 1
            if n > 80 and (str(path.relative_to(PKG)), node.name) not in LONG_OK:
                long.append(f"{node.name} ({n} lines)")
    assert long == []


def test_every_source_folder_ships():
    """setup.py finds packages itself (find_packages): a folder of modules without __init__.py
    would silently be left out of the wheel."""
    from setuptools import find_packages
    found = {f"cernet_cli.{p}" for p in find_packages(str(PKG))} | {"cernet_cli"}
    folders = {".".join(p.parent.relative_to(ROOT).parts) for p in _modules()}
    assert folders <= found
