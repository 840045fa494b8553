"""Signals around a command's end (issue 42, items 16-19), real processes and real signals:

- a second SIGTERM 0.3 s or 50 ms after the first waits for the save and sets the exit code
  (train, record), never the default handler (rc -15 / -2);
- a stop in generate's last phase (scoring, figure, summary) keeps the --json, exit 143;
- a SIGHUP or SIGTERM once the command has written everything, while the process ends, is exit
  129 / 143, not rc -1 / -15 (the handlers cover the whole process);
- `cernet sim serve` stopped by SIGTERM / Ctrl-C exits 143 / 130; `--host ::` serves (or says
  plainly that IPv6 is not available)."""

import json
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import STEPS, SignalAt, invoke
from test_stops import _let_it_compute

from cernet_cli.data.dataset import load_dataset
from cernet_cli.model.memory import load_model

pytestmark = pytest.mark.faults

CLI = [sys.executable, "-c", "from cernet_cli.cli import main; main()"]


def _popen(args, prelude: str = ""):
    code = f"{prelude}from cernet_cli.cli import main; main()"
    return subprocess.Popen(
        [sys.executable, "-c", code, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _wait_for(p, path, timeout=180.0):
    deadline = time.monotonic() + timeout
    while not path.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert p.poll() is None and path.exists(), p.communicate()


def _twice(p, gap: float):
    p.send_signal(signal.SIGTERM)
    time.sleep(gap)
    p.send_signal(signal.SIGTERM)
    try:
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    return err


@pytest.mark.parametrize("gap", [0.3, 0.05], ids=["300ms", "50ms"])
def test_train_second_sigterm_waits_for_the_save(data_file, tmp_path, gap):
    # before: rc -15 (the second signal came while the process ended, at the default handler)
    out = tmp_path / "R"
    p = _popen(
        ["train", "--data", data_file, "--preset", "A", "--epochs", 100000, "--out", out, "--threads", 1, "--device", "cpu"]
        + ["--json", tmp_path / "t.json"]
    )
    _wait_for(p, out / ".cernet.lock")
    _let_it_compute(p.pid, 4.0)
    err = _twice(p, gap)
    assert p.returncode == 143, err
    assert "Traceback" not in err
    mem = load_model(out)
    assert mem.meta["epochs_done"] >= 1 and np.isfinite(mem.meta["min_loss"])
    assert json.loads((out / "run.json").read_text())["interrupted"]
    assert (tmp_path / "t.json").is_file()  # the summary after the save, too


@pytest.mark.parametrize("gap", [0.3, 0.05], ids=["300ms", "50ms"])
def test_record_second_sigterm_waits_for_the_save(tmp_path, gap):
    # before: rc -15 / -2
    out = tmp_path / "rec"
    p = _popen(
        ["record", "--backend", "sim", "-o", "realtime=true", "--letters", "abcd", "--steps", 20, "--out", out]
        + ["--json", tmp_path / "r.json"]
    )
    _wait_for(p, out / "demonstrations.npz")  # letter a saved, b under way
    err = _twice(p, gap)
    assert p.returncode == 143, err
    assert "Traceback" not in err
    assert load_dataset(out / "demonstrations.npz").labels[:1] == ["a"]
    assert json.loads((tmp_path / "r.json").read_text())["interrupted"]


@pytest.mark.parametrize("backend", ["sim", "mujoco"])
@pytest.mark.parametrize("where", ["score", "figure"])
def test_generate_stop_in_the_last_phase_keeps_the_summary(model_dir, tmp_path, monkeypatch, backend, where):
    # before: exit 143 and no --json (the docs say the summary and the figure are kept)
    if backend == "mujoco":
        pytest.importorskip("mujoco")
    import cernet_cli.experiments.generate as G
    import cernet_cli.report.figures as F

    owner, name = (G.Generation, "score") if where == "score" else (F, "plot_letters")
    SignalAt(monkeypatch, owner, name, 1, signal.SIGTERM)
    r = invoke(
        "generate",
        "--model",
        model_dir,
        "--backend",
        backend,
        "--letters",
        "ab",
        "--out",
        tmp_path / "G",
        "--json",
        tmp_path / "g.json",
    )
    assert r.exit_code == 143, r.output
    assert "SIGTERM" in r.stderr
    s = json.loads((tmp_path / "g.json").read_text())
    assert s["finished"] == ["a", "b"] and s["dtw"]["per_letter"]
    assert load_dataset(tmp_path / "G" / "generated.npz").labels == ["a", "b"]
    assert (tmp_path / "G" / "generated.png").stat().st_size > 0


# the process ends slowly (an atexit function sleeping, as the interpreter's own shutdown takes a
# second or more with torch loaded): the signal comes after the command wrote everything
SLOW_END = "import atexit, time; atexit.register(time.sleep, 4); "


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGTERM], ids=["hup", "term"])
def test_a_signal_while_the_process_ends_is_its_exit_code(model_dir, tmp_path, sig):
    # before: rc -1 / -15 (the handlers were restored to the default when the command ended)
    out, js = tmp_path / "G", tmp_path / "g.json"
    p = _popen(["generate", "--model", model_dir, "--letters", "a", "--out", out, "--json", js], prelude=SLOW_END)
    try:
        _wait_for(p, js)
        time.sleep(0.5)  # the command's own end: the process is in its atexit functions
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + sig, err
    assert json.loads(js.read_text())["finished"] == ["a"]
    assert load_dataset(out / "generated.npz").steps == STEPS


def test_a_signal_before_the_command_begins_is_its_exit_code(tmp_path):
    # a stop while the command's modules load (before it created anything): exit 129, nothing made
    out = tmp_path / "rec"
    p = _popen(
        ["record", "--backend", "sim", "--letters", "a", "--out", out],
        prelude="import os, signal, cernet_cli.signals as S; _run = S.run_process; "
        "S.run_process = lambda m: _run(lambda: (os.kill(os.getpid(), signal.SIGHUP), m())); ",
    )
    _, err = p.communicate(timeout=180)
    assert p.returncode == 129, err
    assert not out.exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serving(p, port, host="127.0.0.1", timeout=180.0) -> None:
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    deadline = time.monotonic() + timeout
    while p.poll() is None and time.monotonic() < deadline:
        with socket.socket(fam) as s:
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.1)
    raise AssertionError(p.communicate())


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP], ids=["term", "int", "hup"])
def test_sim_serve_stopped_by_a_signal_says_it_in_its_exit_code(tmp_path, sig):
    # before: exit 0 on SIGTERM and SIGINT
    pytest.importorskip("reachy_sdk_api")
    port = _free_port()
    p = _popen(["sim", "serve", "--as", "reachy", "--port", port, "--json", tmp_path / "s.json"])
    try:
        _serving(p, port)
        p.send_signal(sig)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + sig, err
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["stopped_by"] == signal.Signals(sig).name and s["port"] == port


def _has_ipv6() -> bool:
    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
        return True
    except OSError:
        return False


def test_sim_serve_on_ipv6(tmp_path):
    # before: "cannot serve on :::PORT (...); is another server on that port?" after a raw gRPC log line
    pytest.importorskip("reachy_sdk_api")
    port = _free_port()
    r = subprocess.run(
        [*CLI, "sim", "serve", "--as", "reachy", "--host", "::", "--port", str(port), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert "Traceback" not in r.stderr and "add_port" not in r.stderr and "another server" not in r.stderr, r.stderr
    if _has_ipv6():
        assert r.returncode == 0, r.stderr
        assert f"[::]:{port}" in " ".join(r.stdout.split() + r.stderr.split())
    else:
        lines = [l for l in r.stderr.splitlines() if l.strip()]
        assert r.returncode == 2 and len(lines) == 1 and "IPv6 is not available" in lines[0], r.stderr


def test_sim_serve_without_ipv6_says_so_plainly(monkeypatch):
    """A machine without IPv6 (simulated: every IPv6 socket refused as the kernel refuses it)."""
    pytest.importorskip("reachy_sdk_api")
    import errno

    real = socket.socket

    class NoV6(real):
        def __init__(self, family=socket.AF_INET, *a, **kw):
            if family == socket.AF_INET6:
                raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")
            super().__init__(family, *a, **kw)

    monkeypatch.setattr(socket, "socket", NoV6)
    r = invoke("sim", "serve", "--as", "reachy", "--host", "::", "--port", "0", "--duration", "1")
    assert r.exit_code == 2, r.output
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and "IPv6 is not available on this machine" in lines[0], r.stderr
    assert "another server" not in r.stderr


def test_perturb_stop_while_its_figure_is_drawn_keeps_the_summary(model_dir, tmp_path, monkeypatch):
    """perturb's last phase (the per-step files, the tables, the figure, the summary) runs with stops
    held, as generate's: a SIGTERM while the figure is drawn still writes the figure and the --json,
    and the run exits 143."""
    import cernet_cli.report.figures as F

    SignalAt(monkeypatch, F, "perturbation_figure", 1, signal.SIGTERM)
    out = tmp_path / "P"
    r = invoke(
        "perturb",
        "--model",
        model_dir,
        "--letters",
        "a",
        "--kind",
        "offset",
        "--start",
        10,
        "--end",
        14,
        "--out",
        out,
        "--json",
        tmp_path / "p.json",
    )
    assert r.exit_code == 143, r.output
    s = json.loads((tmp_path / "p.json").read_text())
    assert s["kinds"]["offset"]["modes"] and (out / "offset_perturbation.png").stat().st_size > 0
