"""Every write has one home (cernet_cli/files.py) and every run-folder file name has one
(cernet_cli/run_layout.py): an AST walk of cernet_cli/ refuses a module that writes a file itself
or spells a run folder's file name, so a new one cannot slip in.  Then the homes themselves."""

from __future__ import annotations

import ast
import os
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "cernet_cli"

WRITES_HOME = "cernet_cli/files.py"
NAMES_HOME = "cernet_cli/run_layout.py"
# modules not yet moved (model/ is another room's work): this list only shrinks
OLD_WRITERS = {"cernet_cli/model/checkpoint.py": {"json.dumps", "write_text"}}
OLD_NAMES = {"cernet_cli/model/checkpoint.py", "cernet_cli/cli/train.py"}

# a whole string constant that is a run folder's file name or pattern (a message that mentions
# one has spaces and is not matched), and an f-string that builds seed_NN
NAME = re.compile(r"^(seed_(\*|\d\d)\S*|\S*\.recognition\.json|run\.json|resume\.(json|safetensors)|\.cernet\.lock|sweep\.json)$")
SEED_F = re.compile(r"(^|/)seed_\{\}")
WRITE_MODE = re.compile(r"[wax+]")
WRITERS = {"np.savez", "np.savez_compressed", "np.save", "numpy.savez", "json.dump", "json.dumps", "os.replace", "os.rename"}


def _modules(*folders):
    for folder in folders or (PKG,):
        for p in sorted(folder.rglob("*.py")):
            yield p.relative_to(ROOT).as_posix(), ast.parse(p.read_text(), str(p))


def _dotted(node) -> str:
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return node.id if isinstance(node, ast.Name) else "?"


def writes(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, what) of every call in ``tree`` that writes a file itself."""
    found = []
    for n in ast.walk(tree):
        if not isinstance(n, ast.Call):
            continue
        name = _dotted(n.func)
        last = name.rsplit(".", 1)[-1]
        if name in WRITERS:
            found.append((n.lineno, name))
        elif last in ("write_text", "write_bytes") and name != last:  # Path.write_text, not files.write_text
            found.append((n.lineno, last))
        elif last == "savefig" and name != last:
            found.append((n.lineno, "savefig"))
        elif name in ("open", "io.open", "os.fdopen") or (last == "open" and name.endswith("Path.open")):
            mode = n.args[1] if len(n.args) > 1 else next((k.value for k in n.keywords if k.arg == "mode"), None)
            if isinstance(mode, ast.Constant) and isinstance(mode.value, str) and WRITE_MODE.search(mode.value):
                found.append((n.lineno, f"open(..., {mode.value!r})"))
        elif last == "open" and isinstance(n.func, ast.Attribute):  # path.open("w")
            mode = n.args[0] if n.args else None
            if isinstance(mode, ast.Constant) and isinstance(mode.value, str) and WRITE_MODE.search(mode.value):
                found.append((n.lineno, f".open({mode.value!r})"))
    return found


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for n in ast.walk(tree):
        if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and n.body:
            first = n.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                ids.add(id(first.value))
    return ids


def names(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, text) of every string in ``tree`` (docstrings aside) that spells a run folder's file."""
    docs, found, inside = _docstrings(tree), [], set()
    for n in ast.walk(tree):
        if isinstance(n, ast.JoinedStr):
            shape = "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in n.values)
            inside.update(id(v) for v in n.values)
            if SEED_F.search(shape) or NAME.match(shape):
                found.append((n.lineno, shape))
    for n in ast.walk(tree):
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs | inside and NAME.match(n.value):
            found.append((n.lineno, n.value))
    return found


def test_every_write_goes_through_files():
    bad = []
    for rel, tree in _modules():
        if rel == WRITES_HOME:
            continue
        allowed = OLD_WRITERS.get(rel, set())
        bad += [f"{rel}:{line}: {what}" for line, what in writes(tree) if what not in allowed]
    assert bad == [], "write through cernet_cli/files.py (write_json, write_npz, write_text, write_figure):\n" + "\n".join(bad)


def test_run_folder_names_have_one_home():
    """In the package and in bench/ (which reads run folders back): the names from run_layout."""
    bad = []
    for rel, tree in _modules(PKG, ROOT / "bench"):
        if rel == NAMES_HOME or rel in OLD_NAMES:
            continue
        bad += [f"{rel}:{line}: {text!r}" for line, text in names(tree)]
    assert bad == [], "name run-folder files through cernet_cli/run_layout.py:\n" + "\n".join(bad)


def test_the_checks_see_what_they_refuse():
    """The two walks find each way a module could write or spell a name itself."""
    src = """
import json, os
import numpy as np
def f(out, s):
    np.savez(out / "x.npz", a=1)
    (out / "a.json").write_text(json.dumps({}))
    with open(out / "b", "w") as fh:
        fh.write("x")
    (out / "c").open("a")
    os.replace("a", "b")
    fig.savefig(out / "p.png")
    open(out / "r")  # a read: fine
    return out / "run.json", out / f"seed_{s:02d}.json", out.glob("seed_*.safetensors"), "x.recognition.json"
def g():
    "run.json"  # a docstring
    return "no seed_*.json checkpoints in this folder", "seed_offset", f"seed {1}: fine"
"""
    tree = ast.parse(src)
    assert sorted(w for _, w in writes(tree)) == sorted(
        ["np.savez", "write_text", "json.dumps", "open(..., 'w')", ".open('a')", "os.replace", "savefig"]
    )
    assert sorted(t for _, t in names(tree)) == ["run.json", "seed_*.safetensors", "seed_{}.json", "x.recognition.json"]


def test_old_exceptions_still_needed():
    """The listed modules still do what they are listed for (else the list shrinks)."""
    trees = dict(_modules())
    for rel, allowed in OLD_WRITERS.items():
        assert allowed <= {w for _, w in writes(trees[rel])}, rel
    for rel in OLD_NAMES:
        assert names(trees[rel]), rel


# --- the homes -----------------------------------------------------------------------------------
def test_layout_names():
    from cernet_cli import run_layout as L

    ck = L.seed_checkpoint("/r", 3)
    assert ck == Path("/r/seed_03.safetensors") and L.seed_config("/r", 3) == Path("/r/seed_03.json")
    assert L.recognition_file(ck) == Path("/r/seed_03.recognition.json")
    assert L.seed_stem(12) == "seed_12" and L.is_seed_stem("seed_12") and not L.is_seed_stem("seed_12.recognition")


def test_layout_lists_a_folder(tmp_path):
    from cernet_cli import run_layout as L

    for n in ("seed_00.json", "seed_00.safetensors", "seed_00.recognition.json", "seed_01.json", "run.json", "notes.txt"):
        (tmp_path / n).write_text("{}")
    assert [p.name for p in L.seed_configs(tmp_path)] == ["seed_00.json", "seed_01.json"]
    assert [p.name for p in L.checkpoints(tmp_path)] == ["seed_00.safetensors"]
    assert [p.name for p in L.recognition_files(tmp_path)] == ["seed_00.recognition.json"]
    assert L.foreign_files(tmp_path) == ["notes.txt"]


def test_write_npz_atomic_and_refuses_a_fifo(tmp_path):
    from cernet_cli.files import FileError, write_npz

    p = write_npz(tmp_path / "sub" / "t.npz", {"a": np.arange(3)})
    with np.load(p) as z:
        assert z["a"].tolist() == [0, 1, 2]
    assert sorted(os.listdir(p.parent)) == ["t.npz"]  # no temporary left
    fifo = tmp_path / "f.npz"
    os.mkfifo(fifo)
    with pytest.raises(FileError, match="not a regular file"):
        write_npz(fifo, {"a": np.arange(3)})
    write_npz(fifo, {"a": np.arange(3)}, own=True)  # cernet's own file: replaced, never opened
    assert fifo.is_file()


def test_json_text_one_way():
    from cernet_cli.files import json_plain, json_text

    class Odd:
        def __str__(self):
            return "odd"

    doc = {"x": np.float32(0.5), "n": float("nan"), "t": (1, 2), "p": Path("/a")}
    assert json_text(doc, None) == '{"x": 0.5, "n": null, "t": [1, 2], "p": "/a"}'
    with pytest.raises(TypeError):
        json_text({"o": Odd()})
    assert json_plain({"o": Odd()}, unknown=str) == {"o": "odd"}
    assert json_plain({"o": Odd()}, unknown=lambda v: None) == {"o": None}
