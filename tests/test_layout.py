"""The house rules of the package layout (CONTRIBUTING.md), checked on the source itself."""

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "cernet_cli"
HEAVY = ("torch", "pinocchio", "placo", "rerun", "numba", "scipy", "matplotlib", "dtaidistance", "ray")
# the compiled numba kernel is one long function on purpose (numba compiles one body)
LONG_OK = {("model/window_numba.py", "window")}


def _modules():
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


def test_the_core_imports_no_specific_backend():
    bad = [
        f"{p.relative_to(ROOT)} imports {m}"
        for p in _modules()
        for m in _imports(ast.parse(p.read_text()))
        if m == "cernet_backends" or m.startswith("cernet_backends.")
    ]
    assert bad == []


def test_importing_the_cli_imports_no_heavy_library():
    code = f"import sys, json; import cernet_cli.cli; print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_importing_the_package_is_light_and_the_api_resolves():
    code = (
        "import sys, json; import cernet_cli as c; light = 'torch' not in sys.modules; "
        "names = [n for n in c.__all__ if n != '__version__']; [getattr(c, n) for n in names]; "
        "print(json.dumps([light, len(names)]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    light, n = json.loads(out.stdout.strip().splitlines()[-1])
    assert light and n > 20


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PKG)))
def test_no_function_over_80_lines(path):
    """The body counts (docstring included), not the signature: `ruff format` puts each of a typer
    command's options on its own line, and those are declarations, not code."""
    long = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = node.end_lineno - node.body[0].lineno + 1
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


# --- issue 25: no import circle, no library function over 8 parameters -------------------------------
def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(node, me: str) -> list[str]:
    """The module names an import statement names: ``from a.b import c`` names a.b and a.b.c (c may
    be a module); a relative import is resolved against ``me``'s package."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if not isinstance(node, ast.ImportFrom):
        return []
    base = node.module or ""
    if node.level:
        package = me.split(".")[: len(me.split(".")) - node.level]
        base = ".".join(package + ([base] if base else []))
    return [base] + [f"{base}.{a.name}".lstrip(".") for a in node.names]


def _edges(source: str, me: str, names: set[str]) -> set[str]:
    """The package's modules ``me`` imports, at the top or inside a function (both are edges: a lazy
    import only hides a circle until the function runs); importing a package above itself is none."""
    edges = set()
    for node in ast.walk(ast.parse(source)):
        edges |= {m for m in _imported(node, me) if m in names and m != me and not me.startswith(m + ".")}
    return edges


def _import_graph() -> dict[str, set[str]]:
    """module -> the cernet_cli modules it imports (``_edges``)."""
    names = {_module_name(p) for p in _modules()}
    return {_module_name(p): _edges(p.read_text(), _module_name(p), names) for p in _modules()}


def _cycles(graph: dict[str, set[str]], within: tuple[str, ...]) -> list[list[str]]:
    """Every strongly connected set of more than one module among ``within`` (packages: each with
    the modules under it; Tarjan)."""

    def inside(m: str) -> bool:
        return any(m == w or m.startswith(w + ".") for w in within)

    sub = {m: {n for n in e if inside(n)} for m, e in graph.items() if inside(m)}
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sub.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(sub):
        if v not in index:
            visit(v)
    return out


def _packages() -> list[str]:
    """cernet_cli and every subpackage of it."""
    return sorted(_module_name(p) for p in _modules() if p.name == "__init__.py")


@pytest.mark.parametrize("package", _packages())
def test_no_import_circle(package):
    """No import circle in any subpackage, nor across them (``cernet_cli`` itself: the whole graph)."""
    assert _cycles(_import_graph(), (package,)) == []


def test_every_subpackage_is_checked_for_circles():
    assert {"cernet_cli", "cernet_cli.inference", "cernet_cli.training", "cernet_cli.data", "cernet_cli.cli"} <= set(_packages())


def test_the_import_graph_sees_every_kind_of_import():
    """Top-level and function-level imports, ``from package import module``, ``import a.b``,
    relative imports; a circle of three modules is found, and one outside the package asked is not."""
    names = {"p", "p.a", "p.b", "p.c", "p.d", "q", "q.x", "q.y"}
    src = {
        "p.a": "from p.b import thing\n",
        "p.b": "def f():\n    from p import c\n",
        "p.c": "import p.a\nfrom . import d\n",
        "p.d": "from .. import q\nfrom p import a\n",
        "q.x": "from q import y\n",
        "q.y": "def g():\n    import q.x\n",
    }
    graph = {m: _edges(s, m, names) for m, s in src.items()}
    assert graph == {"p.a": {"p.b"}, "p.b": {"p.c"}, "p.c": {"p.a", "p.d"}, "p.d": {"q", "p.a"}, "q.x": {"q.y"}, "q.y": {"q.x"}}
    assert _cycles(graph, ("p",)) == [["p.a", "p.b", "p.c", "p.d"]]
    assert _cycles(graph, ("q",)) == [["q.x", "q.y"]]
    assert _cycles(graph, ("p.b",)) == []


# functions over 8 parameters allowed outside the CLI (settings travel as one object): the older
# ones left, which only shrink (each with its ``**keywords`` counted)
MANY_PARAMS_OK: set[tuple[str, str]] = set()


def _parameters(node) -> int:
    """What a caller must know: every named parameter (``self``/``cls`` aside), and ``*args`` and
    ``**kwargs`` one each."""
    a = node.args
    names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
    return len(names) - (names[:1] in (["self"], ["cls"])) + (a.vararg is not None) + (a.kwarg is not None)


def _library_modules():
    """The package outside ``cli/``, the built-in backends and the example plugins."""
    yield from (p for p in _modules() if p.relative_to(PKG).parts[0] != "cli")
    for folder in ("backends", "plugins"):
        yield from sorted(p for p in (ROOT / folder).rglob("*.py") if "__pycache__" not in p.parts)


def test_no_library_function_over_8_parameters():
    """Settings travel as one config object (training/config.py, inference/config.py, a backend's
    ``BackendConfig``), not as long parameter lists; the CLI's commands (one parameter per option)
    are not library functions."""
    many = []
    for path in _library_modules():
        rel = str(path.relative_to(ROOT))
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = _parameters(node)
                if n > 8 and (rel, node.name) not in MANY_PARAMS_OK:
                    many.append(f"{rel}:{node.name} ({n})")
    assert many == []


def test_the_parameter_count_counts_what_a_caller_must_know():
    tree = ast.parse("def f(self, a, b=1, *rest, c, **more): ...\ndef g(cls): ...")
    assert [_parameters(node) for node in tree.body] == [5, 0]


# --- docstrings name modules that exist -----------------------------------------------------------
DOC_PATH = re.compile(r"(?<![\w./-])((?:[a-z_0-9]+/)*[a-z_0-9]+\.py)\b")
DOC_DOTTED = re.compile(r"\bcernet_cli(?:\.[a-z_0-9]+)+")
UPSTREAM = {"lerobot/datasets/utils.py"}  # another project's file, named as the source of a format


def _docstrings(tree):
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node)
            if doc:
                yield doc


def _names_a_module(dotted: str) -> bool:
    import importlib.util

    parts = dotted.split(".")
    for i in range(len(parts), 1, -1):  # cernet_cli.training.loop.train: the module part
        try:
            if importlib.util.find_spec(".".join(parts[:i])) is not None:
                return True
        except ImportError:
            continue
    return False


def test_docstrings_name_modules_that_exist():
    """A module path (``training/resume.py``, ``cernet_cli.compute``) in a docstring names a file of
    the repository; no docstring cites the SPEC, which the repository does not have."""
    bad = []
    for path in _modules():
        rel = path.relative_to(ROOT)
        for doc in _docstrings(ast.parse(path.read_text())):
            for m in DOC_PATH.findall(doc):
                places = [PKG / m, ROOT / m, path.parent / m, ROOT / "backends" / m, *PKG.glob(f"*/{m}")]
                if m not in UPSTREAM and not any(p.exists() for p in places):
                    bad.append(f"{rel}: {m}")
            bad += [f"{rel}: {m}" for m in DOC_DOTTED.findall(doc) if not _names_a_module(m)]
            if re.search(r"\bSPEC\b", doc):
                bad.append(f"{rel}: cites SPEC")
    assert bad == []


def test_nothing_cites_the_spec_the_repository_does_not_have():
    """Outside the package too (the README, docs/, tests/, backends/, bench/, examples/, plugins/),
    a fact names the source that exists: the paper's section, a docs/ page, a module or constant,
    Pollen's or ROBOTIS' documentation; never a SPEC document the repository does not have."""
    folders = ("docs", "tests", "backends", "bench", "examples", "plugins")
    files = [ROOT / "README.md", ROOT / "CONTRIBUTING.md"]
    files += [p for d in folders for p in (ROOT / d).rglob("*") if p.is_file() and p.suffix in (".py", ".md", ".toml", ".urdf")]
    bad = [
        f"{p.relative_to(ROOT)}:{i}"
        for p in files
        if p != Path(__file__).resolve()  # this file names the rule
        for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1)
        if re.search(r"\bSPEC\b", line)
    ]
    assert bad == []
