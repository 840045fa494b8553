"""Hostile and useless inputs (issue 13, items 9-11): every case is one clear error (exit 2, one
line on stderr, no traceback), refused before anything large is allocated or anything hangs."""

import json
import os
import shutil

import numpy as np
import pytest
from conftest import invoke, one_line_error

from cernet_cli.model.memory import load_model

pytestmark = [pytest.mark.faults, pytest.mark.timeout(300)]


def _ckpt(model_dir, tmp_path, edit):
    m = tmp_path / "m"
    shutil.copytree(model_dir, m)
    cfg = m / "seed_00.json"
    meta = json.loads(cfg.read_text())
    edit(meta)
    cfg.write_text(json.dumps(meta))
    return m


CHECKPOINTS = {  # before: tracebacks (nodes 200000 allocated 160 GB before the shape check)
    "nodes 200000": (lambda m: m["model"].update(nodes=[200000]), "parameters"),
    "classes as ints": (lambda m: m.update(classes=[1, 2, 3]), "classes"),
    "scaler lo == hi": (lambda m: m.update(scaler={"lo": 0.1, "hi": 0.1}), "scaler"),
    "scaler a string": (lambda m: m.update(scaler={"lo": "a", "hi": 0.1}), "scaler"),
    "steps 0": (lambda m: m.update(steps=0), "steps"),
    "steps 1e10": (lambda m: m.update(steps=10**10), "steps"),
    "dt an array": (lambda m: m.update(dt=[0.05, 0.05]), "dt"),
    "tau nan": (lambda m: m["model"].update(tau=[float("nan")]), "tau"),
}


@pytest.mark.parametrize("case", list(CHECKPOINTS))
def test_hostile_checkpoint(model_dir, tmp_path, case):
    edit, word = CHECKPOINTS[case]
    m = _ckpt(model_dir, tmp_path, edit)
    line = one_line_error(invoke("generate", "--model", m, "--letters", "a", "--out", tmp_path / "G"))
    assert word in line


def test_fifo_config_does_not_hang(model_dir, tmp_path):
    m = tmp_path / "m"
    shutil.copytree(model_dir, m)
    (m / "seed_00.json").unlink()
    os.mkfifo(m / "seed_00.json")
    one_line_error(invoke("generate", "--model", m / "seed_00.safetensors", "--letters", "a", "--out", tmp_path / "G"))
    one_line_error(invoke("generate", "--model", m, "--letters", "a", "--out", tmp_path / "G"))


def _npy_claiming(path, shape):
    from numpy.lib import format as npf

    with open(path, "wb") as fh:
        npf.write_array_header_1_0(fh, {"descr": "<f4", "fortran_order": False, "shape": shape})
        fh.write(np.zeros(30, np.float32).tobytes())


def _bad_json_npz(path):
    np.savez(
        path,
        trajectories=np.zeros((1, 5, 3), np.float32) + np.linspace(0, 0.1, 5)[None, :, None],
        labels=np.array(["a"]),
        dt=np.float64(0.05),
        metadata=np.array("{not json"),
    )


def test_hostile_files(tmp_path, data_file):
    _npy_claiming(tmp_path / "huge.npy", (10**9, 100, 3))
    assert "header claims" in one_line_error(invoke("train", "--data", tmp_path / "huge.npy", "--out", tmp_path / "r"))
    os.mkfifo(tmp_path / "fifo.npz")
    assert "not a regular file" in one_line_error(invoke("train", "--data", tmp_path / "fifo.npz", "--out", tmp_path / "r"))
    _bad_json_npz(tmp_path / "meta.npz")
    line = one_line_error(invoke("data", "info", tmp_path / "meta.npz"))
    assert "metadata is not valid JSON" in line  # before: "truncated or corrupt array"


@pytest.mark.parametrize("opt", [["--lr", "inf"], ["--lr", "nan"], ["--tau", "nan"], ["--alpha", "nan"]])
def test_useless_training_refused_up_front(data_file, tmp_path, opt):
    # before: trained to NaN, exit 0, Infinity/NaN in the JSON, unloadable afterwards
    line = one_line_error(invoke("train", "--data", data_file, "--preset", "A", "--epochs", 2, "--out", tmp_path / "r", *opt))
    assert opt[0].strip("-") in line or "learning rate" in line
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").glob("seed_*"))


def test_nan_loss_stops_and_keeps_the_last_finite_checkpoint(data_file, tmp_path, monkeypatch):
    from helpers import nan_epochs

    nan_epochs(monkeypatch, lambda k: k > 3)
    r = invoke(
        "train", "--data", data_file, "--preset", "A", "--epochs", 50, "--out", tmp_path / "r", "--json", tmp_path / "t.json"
    )
    assert r.exit_code == 2 and "Traceback" not in r.output
    line = [l for l in r.stderr.splitlines() if l.startswith("error:")][0]  # after the progress lines
    # epochs 4-7 each went back to the best weights (training/recovery.py); then it gave up
    assert "diverged" in line and "epoch 8" in line
    mem = load_model(tmp_path / "r")
    assert mem.meta["best_epoch"] <= 2 and np.isfinite(mem.meta["min_loss"])
    for f in (tmp_path / "r").glob("*.json"):  # strict JSON: no NaN / Infinity
        json.loads(f.read_text(), parse_constant=lambda c: pytest.fail(f"{f.name}: {c}"))


BACKEND_OPTS = [  # before: accepted, failing late (noise=1e6 only at save, losing the run) or never
    ("sim", "realtime=maybe"),
    ("sim", "ik_iters=-1"),
    ("sim", "noise=1e6"),
    ("sim", "max_joint_step=1e9"),
    ("dynamixel", "retries=-1"),
    ("dynamixel", "timeout_ms=-5"),
    ("dynamixel", "max_joint_step=-1"),
    ("dynamixel", "max_joint_step=1e9"),
    ("dynamixel", "release_s=-1"),
]


@pytest.mark.parametrize("backend, opt", BACKEND_OPTS, ids=[f"{b}-{o}" for b, o in BACKEND_OPTS])
def test_backend_option_values_checked(model_dir, tmp_path, backend, opt):
    line = one_line_error(
        invoke("generate", "--model", model_dir, "--backend", backend, "-o", opt, "--letters", "a", "--out", tmp_path / "G")
    )
    assert opt.split("=")[0] in line


def test_rerun_message_keeps_its_text(model_dir, tmp_path):
    # before: "serve:abc" was printed as "serve🔤" (rich emoji codes)
    line = one_line_error(
        invoke("generate", "--model", model_dir, "--letters", "a", "--rerun", "serve:abc", "--out", tmp_path / "G")
    )
    assert "serve:abc" in line


def test_install_hint_keeps_its_extra():
    from cernet_cli.cli.backends import backend_info
    from cernet_cli.robot.backend import Backend

    class NeedsX(Backend):
        name, extra, requires = "needsx", "dynamixel", ("no_such_module_x",)

    assert "cernet[dynamixel]" in NeedsX.install_hint()
    rows = {r["name"]: r for r in backend_info()}
    assert set(rows["dynamixel"].get("variants", {})) == {"serial", "can"}  # usability per transport


def test_data_import_out_dir_writes_inside(tmp_path, data_file):
    d = tmp_path / "outdir"
    d.mkdir()
    r = invoke("data", "import", data_file, "--out", d)
    assert r.exit_code == 0, r.output
    assert (d / "abc.npz").is_file() and not (tmp_path / "outdir.npz").exists()
