"""Every script in examples/ runs (``--quick``) and prints what it promises."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(name: str, *args: str) -> str:
    r = subprocess.run([sys.executable, str(EXAMPLES / name), "--quick", *args], capture_output=True, text=True,
                       timeout=180, cwd=EXAMPLES.parent)
    assert r.returncode == 0, f"{name} failed:\n{r.stdout}\n{r.stderr}"
    return r.stdout


def test_every_example_is_tested():
    assert {p.name for p in EXAMPLES.glob("*.py")} == {"train_and_generate.py", "infer_from_recording.py",
                                                       "custom_backend.py"}


def test_train_and_generate(tmp_path):
    out = run("train_and_generate.py", "--out", str(tmp_path / "run"))
    assert (tmp_path / "run" / "seed_00.safetensors").exists()
    dtw = {m.group(1): float(m.group(2)) for m in re.finditer(r"^([a-z]): DTW ([\d.]+) m$", out, re.M)}
    assert sorted(dtw) == ["a", "b", "c"] and all(0 < v < 1.0 for v in dtw.values()), out


def test_infer_from_recording():
    out = run("infer_from_recording.py")
    rows = re.findall(r"^drawn ([a-z]): top-1 ([a-z]), top-2 ([a-z]), past-reconstruction MSE ([\d.e+-]+)$", out, re.M)
    assert [r[0] for r in rows] == ["l", "o"], out
    assert all(r[1] != r[2] for r in rows)
    assert re.search(r"^top-1 [0-2]/2;", out, re.M)


def test_custom_backend():
    out = run("custom_backend.py")
    m = re.search(r"^a: followed with mean error ([\d.]+) mm", out, re.M)
    assert m and 0 < float(m.group(1)) < 20, out
    m = re.search(r"recorded a demonstration of 'a': \(100, 3\), ([\d.]+) mm from what the hand drew", out)
    assert m and float(m.group(1)) < 1.0, out
