"""The example third-party backend: plugins/cernet-plotter, a GRBL pen plotter over serial.

The plugin is really installed into the running environment (``pip install -e --no-deps``) and
found through the ``cernet.backends`` entry point, then driven against the emulated plotter on a
pseudo-terminal: the protocol, the frame mapping, the safe stop, compliance and hand moves, and
record / generate / infer through cernet itself.
"""

from __future__ import annotations

import importlib
import json
import site
import subprocess
import sys
import sysconfig
import time
from importlib.metadata import PackageNotFoundError, entry_points, version
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "plugins" / "cernet-plotter"
CERNET = [str(Path(sys.executable).with_name("cernet"))]


def _activate_editable_pth() -> None:
    """A .pth written after start-up is not read by this process: read the plugin's one now."""
    sp = sysconfig.get_paths()["purelib"]
    for pth in Path(sp).glob("__editable__*cernet_plotter*.pth"):
        site.addpackage(sp, pth.name, None)
    importlib.invalidate_caches()


@pytest.fixture(scope="session")
def plugin():
    """Install plugins/cernet-plotter into this environment and check the entry point is live."""
    # build with this environment's setuptools when it is new enough (no download), else isolated
    try:
        isolated = tuple(int(p) for p in version("setuptools").split(".")[:2]) < (77, 0)
    except PackageNotFoundError:
        isolated = True
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--disable-pip-version-check", "--no-deps", "-e", str(PLUGIN)]
    r = subprocess.run(cmd + ([] if isolated else ["--no-build-isolation"]), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"pip install of the plugin failed:\n{r.stdout}\n{r.stderr}"
    _activate_editable_pth()
    eps = {ep.name: ep for ep in entry_points(group="cernet.backends")}
    assert "plotter" in eps, f"no 'plotter' entry point after installing: {sorted(eps)}"
    assert eps["plotter"].dist.name == "cernet-plotter"
    import cernet_plotter

    assert Path(cernet_plotter.__file__).resolve().is_relative_to(PLUGIN), cernet_plotter.__file__
    return cernet_plotter


@pytest.fixture
def emu(plugin):
    from cernet_plotter.emulator import PtyPlotter

    with PtyPlotter() as e:
        yield e


def _backend(port, **kw):
    from cernet_cli.robot.registry import make_backend

    return make_backend("plotter", {"port": port, **kw})


# --- discovery ----------------------------------------------------------------------------------
def test_discovered_as_a_third_party_backend(plugin):
    from cernet_cli.robot.backend import Backend
    from cernet_cli.robot.registry import discover, get_backend_class

    entry = discover()["plotter"]
    assert entry.dist == "cernet-plotter" and entry.value == "cernet_plotter:PlotterBackend"
    cls = get_backend_class("plotter")
    assert issubclass(cls, Backend) and cls is plugin.PlotterBackend
    assert cls.missing() == []  # pyserial is here


def test_cernet_backends_lists_it(plugin, tmp_path):
    out = tmp_path / "b.json"
    r = subprocess.run(CERNET + ["backends", "--json", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "plotter" in r.stdout
    data = json.loads(out.read_text())
    rows = data if isinstance(data, list) else data.get("backends", data)
    text = json.dumps(rows)
    assert "plotter" in text and "cernet-plotter" in text


# --- mapping and options --------------------------------------------------------------------------
def test_frame_mapping_round_trip_and_pen(plugin):
    b = plugin.PlotterBackend(port="x", origin_x=0.1, origin_y=0.05, scale=0.5)
    xyz, down = b.to_machine([0.3, 0.25, -0.40])
    assert down and np.allclose(xyz, [100.0, 100.0, 0.0])
    assert np.allclose(b.to_robot(xyz), [0.3, 0.25, -0.40])
    xyz, down = b.to_machine([0.3, 0.25, -0.40 + 0.002])  # within pen_threshold: still down
    assert down and xyz[2] == 0.0
    xyz, down = b.to_machine([0.3, 0.25, -0.36])  # 4 cm up -> Z = 40 * 0.25 = 10 mm
    assert not down and xyz[2] == pytest.approx(10.0)
    assert b.to_robot(xyz)[2] == pytest.approx(-0.36)
    # the loop's workspace box is the bed: 300 mm at scale 0.5 = 0.6 m from the origin
    lo, hi = b.features.workspace
    assert np.allclose(lo[:2], [0.1, 0.05]) and np.allclose(hi[:2], [0.7, 0.65])
    m3 = plugin.PlotterBackend(port="x", pen="m3", pen_lift=0.03)
    assert m3.to_robot([0, 0, 0], spindle_on=True)[2] == pytest.approx(-0.40)
    assert m3.to_robot([0, 0, 0], spindle_on=False)[2] == pytest.approx(-0.37)


def test_bad_options_and_ports_are_one_clear_error(plugin):
    from cernet_cli.robot.backend import BackendError

    with pytest.raises(BackendError, match="pen must be one of"):
        _backend("x", pen="laser")
    with pytest.raises(BackendError, match="no option"):
        _backend("x", speed=3)
    with pytest.raises(BackendError, match="serial port"):
        _backend("").connect()
    with pytest.raises(BackendError, match="cannot open serial port"):
        _backend("/dev/does-not-exist").connect()


# --- the emulator's GRBL ---------------------------------------------------------------------------
def test_emulator_speaks_grbl(plugin):
    from cernet_plotter.emulator import EmulatedPlotter

    e = EmulatedPlotter(max_rate=6000)
    assert e.line("G21") == b"ok\r\n"
    assert e.line("G1 X10") == b"error:22\r\n"  # no feed rate yet
    assert e.line("G7") == b"error:20\r\n"
    assert e.line("G1 X") == b"error:1\r\n"
    assert e.line("$FOO") == b"error:3\r\n"
    assert e.line("G1 X60 Y80 F3000") == b"ok\r\n"
    e.advance(0.5)  # 3000 mm/min = 50 mm/s
    assert np.linalg.norm(e.pos[:2]) == pytest.approx(25.0, abs=0.01)
    assert e.status_report().startswith(b"<Run|MPos:15.000,20.000,")
    e.advance(5.0)
    assert np.allclose(e.pos[:2], [60, 80]) and e.state == "Idle"
    assert e.line("G1 X400 F3000").startswith(b"ALARM:2")  # off the bed
    assert e.line("G1 X0") == b"error:9\r\n"  # locked out
    assert e.line("$X").startswith(b"[MSG:Caution: Unlocked]")
    assert not e.move_by_hand([1, 2, 3])  # steppers hold
    assert e.line("$SLP").startswith(b"ok")
    assert e.move_by_hand([1, 2, 3]) and np.allclose(e.pos, [1, 2, 3])
    assert e.line("G1 X5") == b"error:9\r\n"
    assert e.soft_reset().endswith(b"[MSG:'$H'|'$X' to unlock]\r\n")  # GRBL wakes from sleep in alarm


def test_grbl_client_over_the_pty(emu):
    from cernet_plotter.grbl import GrblClient, GrblError

    g = GrblClient(emu.port, timeout=2.0)
    try:
        g.reset()
        st = g.status()
        assert st.state == "Idle" and st.planner_free == 15
        g.send("G21")
        with pytest.raises(GrblError, match="error:20"):
            g.send("G7")
        g.send("G1 X20 Y10 Z0 F600")  # 10 mm/s: slow
        time.sleep(0.3)
        st = g.status()
        assert st.state == "Run" and 0 < st.mpos[0] < 20
        g.realtime(b"!")
        time.sleep(0.1)
        held = g.status()
        assert held.state.startswith("Hold")
        time.sleep(0.2)
        assert g.status().mpos == held.mpos  # a feed hold stops the carriage
    finally:
        g.close()


# --- the backend ------------------------------------------------------------------------------------
def test_connect_unlocks_and_sets_millimetres_absolute(plugin):
    from cernet_cli.robot.backend import BackendError
    from cernet_plotter.emulator import PtyPlotter

    with PtyPlotter(alarm_at_start=True) as e:
        with _backend(e.port) as b:
            assert e.plotter.state == "Idle"
            assert e.plotter.log[:4] == ["$X", "G21", "G90", "G94"]
            assert b.observe()[2] == pytest.approx(-0.40 + 20 / 1000 / 0.25)  # pen up
    with PtyPlotter(alarm_at_start=True) as e:
        with pytest.raises(BackendError, match="alarm"):
            _backend(e.port, unlock=False).connect()


def test_loop_moves_it_at_a_feed_limited_speed_and_bounds_targets(emu):
    from cernet_cli.robot.loop import ControlLoop, session
    from cernet_cli.robot.safety import SafetyLimits

    emu.plotter.max_rate = 3000.0  # 50 mm/s = 2.5 mm per tick
    with session(_backend(emu.port)) as b:
        loop = ControlLoop(b)
        x0 = loop.observe()
        target = np.array([0.30, 0.20, -0.40])
        seen, when = [x0], [time.monotonic()]
        for _ in range(10):
            loop.move(target)
            seen.append(loop.observe())
            when.append(time.monotonic())
        seen = np.array(seen)
        # over the whole move (robust to scheduling jitter on a loaded machine): never faster than
        # the plotter's rate, but close to it
        path = np.linalg.norm(np.diff(seen[:, :2], axis=0), axis=1).sum()
        speed = path / (when[-1] - when[0])
        assert 0.05 * 0.5 < speed < 0.05 * 1.15, speed
        assert np.linalg.norm(seen[-1, :2] - target[:2]) > 0.01  # still on its way: the rate limits it
        assert loop.stats.by_step > 0  # 2 cm per tick cap applied
        # a target off the bed is clipped to the workspace, never sent (the widest step the hard
        # limit allows, so only the box clips it; a 5 m step per tick is refused outright)
        from cernet_cli.robot.safety import HARD_MAX_STEP

        with pytest.raises(ValueError, match="max_step"):
            SafetyLimits.from_features(b.features, max_step=5.0)
        wide = ControlLoop(b, SafetyLimits.from_features(b.features, max_step=HARD_MAX_STEP))
        x = wide.observe()
        lo, hi = b.features.workspace
        sent = wide.move([lo[0] - 0.05, x[1], x[2]])
        assert np.allclose(sent, [lo[0], x[1], x[2]]) and wide.stats.by_workspace == 1 and wide.stats.by_step == 0
        time.sleep(0.1)
        assert emu.plotter.state != "Alarm"
        assert min(emu.plotter.pos[2], *[p[2] for _, p, _ in emu.plotter.planner]) >= 0.0
    lo, hi = b.features.workspace  # the whole box maps onto the bed
    assert np.allclose(b.to_machine(lo)[0][:2], 0) and np.allclose(b.to_machine(hi)[0][:2], [300, 300])


def test_close_stops_a_move_and_lifts_the_pen(emu):
    emu.plotter.max_rate = 600.0  # 10 mm/s
    b = _backend(emu.port)
    b.connect()
    b.observe()
    b.command(np.array([0.35, 0.25, -0.40]))  # a long slow move, pen down
    time.sleep(0.3)
    b.close()
    p = emu.plotter
    assert p.state == "Idle" and not p.planner
    assert 0 < p.pos[0] < 100  # stopped part way
    assert p.pos[2] == pytest.approx(20.0)  # pen up
    assert "\x18" not in "".join(p.log)
    b.close()  # twice is fine


def test_ctrl_c_in_the_loop_leaves_the_plotter_safe(emu):
    from cernet_cli.robot.loop import ControlLoop, session

    emu.plotter.max_rate = 600.0
    with pytest.raises(KeyboardInterrupt):
        with session(_backend(emu.port)) as b:
            loop = ControlLoop(b)
            loop.observe()
            for t in range(5):
                loop.move([0.20, 0.10, -0.40])
            raise KeyboardInterrupt
    p = emu.plotter
    assert not p.planner and p.state == "Idle" and p.pos[2] == pytest.approx(20.0)


@pytest.mark.parametrize("release", ["slp", "m18"])
def test_compliant_lets_a_person_move_the_carriage(emu, release):
    from cernet_cli.robot.backend import BackendError

    with _backend(emu.port, release=release) as b:
        b.set_compliant(True)
        assert not emu.plotter.steppers
        assert emu.plotter.move_by_hand([100.0, 50.0, 0.0])
        assert np.allclose(b.observe(), [0.25, 0.08, -0.40])
        with pytest.raises(BackendError, match="motors are off"):
            b.command(np.array([0.2, 0.1, -0.4]))
        b.set_compliant(False)
        assert emu.plotter.steppers and emu.plotter.state == "Idle"
        assert np.allclose(b.observe(), [0.25, 0.08, -0.40])  # it holds where the hand left it
        assert not emu.plotter.move_by_hand([0.0, 0.0, 0.0])
        b.observe()
        b.command(np.array([0.26, 0.08, -0.40]))
        time.sleep(0.3)
        assert b.observe()[0] == pytest.approx(0.26, abs=1e-4)
    assert ("$SLP" if release == "slp" else "M18") in emu.plotter.log


def test_a_plotter_that_stops_answering_is_one_error_and_close_still_returns(plugin):
    from cernet_cli.robot.backend import BackendError
    from cernet_plotter.emulator import PtyPlotter

    e = PtyPlotter().start()
    b = _backend(e.port, timeout=0.5)
    b.connect()
    b.observe()
    e.plotter.silent = True  # powered off: no answer
    with pytest.raises(BackendError, match="no status report from GRBL within 0.5 s"):
        b.observe()
    with pytest.raises(BackendError, match="no reply from GRBL to 'G1 X"):
        b.command(np.array([0.2, 0.1, -0.4]))
    e.stop()  # unplugged
    with pytest.raises(BackendError, match="still plugged in"):
        b.observe()
    t0 = time.monotonic()
    b.close()
    assert time.monotonic() - t0 < 5 and b.grbl is None


def test_emulator_command_line(plugin):
    p = subprocess.Popen(
        [sys.executable, "-m", "cernet_plotter.emulator", "--max-rate", "6000"], stdout=subprocess.PIPE, text=True
    )
    try:
        port = p.stdout.readline().strip()
        assert port.startswith("/dev/")
        with _backend(port) as b:
            assert b.observe()[2] == pytest.approx(-0.32)
    finally:
        p.send_signal(2)
        assert p.wait(timeout=10) == 0


def test_servo_pen_mode(emu):
    with _backend(emu.port, pen="m3", pen_s=700) as b:
        b.observe()
        b.command(np.array([0.16, 0.04, -0.40]))
        time.sleep(0.2)
        assert emu.plotter.spindle and b.observe()[2] == pytest.approx(-0.40)
        b.observe()
        b.command(np.array([0.16, 0.04, -0.35]))
        time.sleep(0.2)
        assert not emu.plotter.spindle and b.observe()[2] == pytest.approx(-0.38)
    assert "M3 S700" in emu.plotter.log and "M5" in emu.plotter.log


# --- record, generate, infer through cernet ---------------------------------------------------------
STEPS = 40


@pytest.fixture(scope="module")
def letters():
    from cernet_cli.data.alphabet import builtin_alphabet

    return builtin_alphabet(steps=STEPS).select("lo")


def _hand_paths(plugin, ds):
    b = plugin.PlotterBackend(port="x")
    return [np.array([b.to_machine(p)[0] for p in traj.astype(float)]) for traj in ds.trajectories]


@pytest.mark.slow
def test_cernet_record_through_the_plotter(plugin, letters, tmp_path):
    """`cernet record --backend plotter`: a (scripted) person draws l and o on the compliant plotter."""
    from cernet_cli.data.dataset import load_dataset
    from cernet_plotter.emulator import PtyPlotter

    with PtyPlotter(hand_paths=_hand_paths(plugin, letters)) as e:
        out = tmp_path / "rec.npz"
        r = subprocess.run(
            CERNET
            + [
                "record",
                "--backend",
                "plotter",
                "-o",
                f"port={e.port}",
                "--letters",
                "lo",
                "--steps",
                str(STEPS),
                "--countdown",
                "0",
                "--out",
                str(out),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stdout + r.stderr
    ds = load_dataset(out)
    assert ds.labels == ["l", "o"] and ds.steps == STEPS and ds.metadata["robot"] == "plotter"
    for got, want in zip(ds.trajectories, letters.trajectories):
        # what the plotter measured is what the hand drew (a tick or two of timing slack)
        d = np.linalg.norm(got[:, None, :] - want[None, :, :], axis=-1).min(axis=1)
        assert d.max() < 0.01
        assert np.ptp(got[:, 0]) == pytest.approx(np.ptp(want[:, 0]), abs=0.005)
    assert e.plotter.steppers  # stiff again after recording


@pytest.fixture(scope="module")
def model_dir(letters, tmp_path_factory):
    from cernet_cli.data.dataset import save_dataset
    from cernet_cli.training.config import BPTTConfig, TrainConfig
    from cernet_cli.training.loop import train

    out = tmp_path_factory.mktemp("plotter_model")
    data = save_dataset(letters, out.parent / "plotter_letters.npz")  # on disk, as a user's data is: --reference auto finds it
    train(TrainConfig(preset="A", seeds=1, epochs=150, rule=BPTTConfig(lr=2e-2)), str(data), out=out)
    return out


@pytest.fixture(scope="module")
def model(model_dir):
    from cernet_cli.model.memory import load_model

    return load_model(model_dir)


@pytest.mark.slow
def test_cernet_generate_through_the_plotter(plugin, model_dir, letters, tmp_path):
    """`cernet generate --backend plotter`: closed loop, the plotter's measured position fed back."""
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.metrics.dtw import dtw_score
    from cernet_plotter.emulator import PtyPlotter

    with PtyPlotter() as e:
        r = subprocess.run(
            CERNET
            + [
                "generate",
                "-m",
                str(model_dir),
                "--backend",
                "plotter",
                "-o",
                f"port={e.port}",
                "--letters",
                "lo",
                "--steps",
                str(STEPS),
                "--out",
                str(tmp_path),
                "--json",
                str(tmp_path / "g.json"),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0, r.stdout + r.stderr
        assert sum(l.startswith("G1") for l in e.plotter.log) >= 2 * STEPS
        assert e.plotter.state == "Idle" and e.plotter.pos[2] == pytest.approx(20.0)  # left pen up
    summary = json.loads((tmp_path / "g.json").read_text())
    assert summary["backend"] == "plotter" and summary["letters"] == ["l", "o"]
    steps = np.load(tmp_path / "steps.npz")
    observed, commands = steps["observed"], steps["commands"]
    assert observed.shape == (2, STEPS, 3) and np.isfinite(observed).all()
    assert np.allclose(load_dataset(tmp_path / "generated.npz").trajectories, observed, atol=1e-6)
    # the plotter follows the bounded commands: the measured position is close to the command sent
    lag = np.linalg.norm(observed - commands, axis=-1)
    move = np.linalg.norm(np.diff(commands, axis=1), axis=-1)
    assert np.median(lag) < 0.004 and np.median(lag) < 0.6 * np.median(move)
    # and draws the right letters: each is closer to its own letter than to the other
    own = [dtw_score(observed[i], letters.trajectories[i]) for i in range(2)]
    other = [dtw_score(observed[i], letters.trajectories[1 - i]) for i in range(2)]
    assert own[0] < other[0] and own[1] < other[1], (own, other)
    assert summary["dtw"]["per_letter"]["l"] == pytest.approx(own[0], rel=0.05)


@pytest.mark.slow
def test_cernet_infer_through_the_plotter(plugin, model_dir, model, letters, tmp_path):
    """`cernet infer --backend plotter`: online inference while a (scripted) person draws an o
    on the compliant plotter (through the API when the command is not there)."""
    from cernet_cli.cli import COMMANDS
    from cernet_plotter.emulator import PtyPlotter

    with PtyPlotter(hand_paths=_hand_paths(plugin, letters.select("o"))) as e:
        if "infer" in [c[0] for c in COMMANDS]:
            r = subprocess.run(
                CERNET
                + [
                    "infer",
                    "-m",
                    str(model_dir),
                    "--backend",
                    "plotter",
                    "-o",
                    f"port={e.port}",
                    "--optimizer",
                    "adam",
                    "--alpha-c",
                    "0.1",
                    "--iters",
                    "5",
                    "--out",
                    str(tmp_path),
                    "--json",
                    str(tmp_path / "i.json"),
                ],
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert r.returncode == 0, r.stdout + r.stderr
            summary = json.loads((tmp_path / "i.json").read_text())
            assert summary["backend"] == "plotter" and summary["steps"] == STEPS
            xs, top1, mse = np.load(tmp_path / "live.npz")["observed"], summary["top1"], summary["mse"]
        else:
            from cernet_cli.inference.config import InferConfig
            from cernet_cli.inference.live import recognise_live
            from cernet_cli.robot.loop import session

            with session(_backend(e.port)) as b:
                xs, results = recognise_live(model, b, InferConfig(optimizer="adam", alpha_c=0.1, iters=5))
            top1, mse = results[-1].top1, results[-1].mse
        assert e.plotter.steppers  # stiff again afterwards
    # the plotter saw the hand's letter (it may skip a sample when inference is slower than 20 Hz)
    d = np.linalg.norm(xs[:, None, :] - letters.trajectories[1][None].astype(float), axis=-1).min(axis=1)
    assert len(xs) == STEPS and d.max() < 0.01
    assert np.isfinite(mse) and top1 == "o"
