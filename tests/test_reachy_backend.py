"""The Reachy backend against the simulated Reachy server, through the unmodified reachy-sdk:
the Backend API, faults (server stopped mid-recording / mid-generation, bad commands, IK
failure) and `cernet record / generate / perturb --backend reachy` end to end."""

from __future__ import annotations

import importlib.util
import json
import threading
import time

import numpy as np
import pytest

pytest.importorskip("reachy_sdk_api")
pytest.importorskip("grpc")
pytest.importorskip("placo")
if importlib.util.find_spec("reachy_sdk") is None:
    pytest.skip("reachy-sdk is not installed (scripts/install_reachy.sh)", allow_module_level=True)

from typer.testing import CliRunner  # noqa: E402

from cernet_backends.reachy import ReachyBackend, home_pose  # noqa: E402
from cernet_backends.reachy.server import HOME_POSE, Person, ReachySimServer  # noqa: E402
from cernet_cli.cli import app  # noqa: E402
from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset
from cernet_cli.experiments.record import RecordOptions, record
from cernet_cli.robot.backend import BackendError
from cernet_cli.robot.registry import make_backend

HOME_TIP = HOME_POSE[:3, 3]
FAST = dict(host="127.0.0.1", home_duration=0.3, release_s=0.1, timeout=2.0)


def wait_until(cond, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        time.sleep(0.02)
    return cond()


@pytest.fixture
def server():
    srv = ReachySimServer(port=0)
    srv.start()
    yield srv
    srv.stop()


def backend(srv, **opts):
    return ReachyBackend(**{**FAST, "port": srv.port, **opts})


def free_port():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# --- options ------------------------------------------------------------------------------------
def test_options_and_discovery():
    be = make_backend("reachy")  # through the entry point, not connected
    assert isinstance(be, ReachyBackend)
    assert be.opts["host"] == "reachy.local" and be.opts["port"] == 50055 and be.opts["arm"] == "left"
    with pytest.raises(BackendError, match="arm must be left or right"):
        ReachyBackend(arm="middle")
    with pytest.raises(BackendError, match="no option"):
        ReachyBackend(hots="127.0.0.1")
    with pytest.raises(BackendError, match="port"):
        ReachyBackend(port="abc")
    with pytest.raises(BackendError, match="on_close"):
        ReachyBackend(on_close="drop")
    # the right arm mirrors the left one: home pose and workspace through y = 0
    right = ReachyBackend(arm="right")
    T = home_pose("right")
    np.testing.assert_allclose(T[:3, 3], HOME_TIP * [1, -1, 1])
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=2e-3)
    (lo, hi), (llo, lhi) = right.features.workspace, ReachyBackend.features.workspace
    assert lo[1] == -lhi[1] and hi[1] == -llo[1]
    assert right.part == "r_arm"


def test_cernet_backends_says_what_is_missing(monkeypatch):
    import importlib.util as iu

    from cernet_cli.cli.backends import backend_info
    from cernet_cli.robot.registry import get_backend_class

    row = next(r for r in backend_info() if r["name"] == "reachy")
    assert row["usable"] and row["missing"] == []
    real = iu.find_spec
    monkeypatch.setattr(iu, "find_spec", lambda name, *a: None if name in ("reachy_sdk", "grpc") else real(name, *a))
    row = next(r for r in backend_info() if r["name"] == "reachy")
    assert not row["usable"] and row["missing"] == ["reachy_sdk", "grpc"]
    assert "cernet[reachy]" in row["install"] and "install_reachy.sh" in row["install"]
    with pytest.raises(BackendError, match=r"needs reachy_sdk, grpc.*cernet\[reachy\]"):
        get_backend_class("reachy")


def test_nothing_listening_is_a_quick_clear_error():
    be = ReachyBackend(host="127.0.0.1", port=free_port(), timeout=2.0)
    t0 = time.monotonic()
    with pytest.raises(BackendError, match="cannot reach the Reachy SDK server"):
        be.connect()
    assert time.monotonic() - t0 < 5
    be.close()  # nothing to close: no error


def test_a_robot_without_the_requested_arm(server):
    be = backend(server, arm="right")
    with pytest.raises(BackendError, match="has no right arm"):
        be.connect()


# --- the Backend API ----------------------------------------------------------------------------
def test_connect_home_observe_command_close(server):
    be = backend(server)
    be.connect()
    try:
        be.home()
        np.testing.assert_allclose(be.observe(), HOME_TIP, atol=3e-3)
        q = be.joint_positions()
        assert list(q) == list(server.arm.joint_names)
        np.testing.assert_allclose(list(q.values()), server.arm.q, atol=2e-3)
        # a straight 6 cm line at 20 Hz: the measured tip follows it with the servo lag
        start = be.observe()
        line = start + np.linspace(0, 1, 30)[:, None] * np.array([-0.04, -0.03, -0.03])
        be.reset_clock()
        seen = []
        for x in line:
            be.command(x)
            be.tick()
            seen.append(be.observe())
        seen = np.array(seen)
        assert np.linalg.norm(seen[-1] - line[-1]) < 5e-3
        assert np.max(np.linalg.norm(seen - line, axis=1)) < 1.5e-2  # tracking, not jumping
        assert np.linalg.norm(seen[-1] - start) > 0.05  # and it really moved
        # the observation is the simulated joints' FK, not the command
        np.testing.assert_allclose(be.observe(), server.kin.fk(server.arm.q), atol=2e-3)
        # every SDK call went to the server
        assert server.counts["ComputeArmIK"] >= 30 and server.counts["ComputeArmFK"] >= 30
    finally:
        be.close()
    assert wait_until(lambda: server.arm.compliant)  # on_close=release: turn_off_smoothly
    be.close()  # idempotent
    with pytest.raises(BackendError, match="not connected"):
        be.observe()


def test_the_right_arm():
    srv = ReachySimServer(port=0, right_arm=True)
    srv.start()
    try:
        with backend(srv, arm="right") as be:
            be.home()
            np.testing.assert_allclose(be.observe(), HOME_TIP * [1, -1, 1], atol=3e-3)
            x = be.observe()
            for k in range(1, 11):
                be.command(x + k * np.array([-0.003, -0.003, 0.0]))
                be.tick()
            assert wait_until(lambda: np.linalg.norm(be.observe() - (x + [-0.03, -0.03, 0])) < 3e-3)
            assert list(be.joint_positions())[0] == "r_shoulder_pitch"
        assert wait_until(lambda: srv.sides["right"].arm.compliant and not srv.sides["left"].arm.compliant)
    finally:
        srv.stop()


def test_close_can_hold(server):
    with backend(server, on_close="hold") as be:
        be.set_compliant(False)
    time.sleep(0.2)
    assert not server.arm.compliant


def test_compliance_toggles(server):
    with backend(server) as be:
        be.set_compliant(True)
        assert wait_until(lambda: server.arm.compliant)
        assert all(j.compliant for j in be.chain)
        be.set_compliant(False)
        assert wait_until(lambda: not server.arm.compliant)
        q = server.arm.q.copy()
        time.sleep(0.2)
        np.testing.assert_allclose(server.arm.q, q, atol=1e-3)  # stiff: holds where it was


def test_bad_commands_are_refused_and_the_arm_stays_usable(server):
    with backend(server) as be:
        be.home()
        x = be.observe()
        for bad in ([0.3, 0.2], "abc", [np.nan, 0.2, -0.3], [0.3, np.inf, -0.3]):
            with pytest.raises(BackendError, match="tip target"):
                be.command(bad)
        with pytest.raises(BackendError, match="out of range"):
            be.command([0.9, 0.2, -0.3])
        with pytest.raises(BackendError, match="no joint solution"):
            be.command([0.6, 0.75, 0.0])  # inside ±0.8 m, beyond the arm's reach
        q_before = server.arm.q.copy()
        time.sleep(0.1)
        np.testing.assert_allclose(server.arm.q, q_before, atol=1e-4)  # nothing was sent
        be.command(x + [0.0, 0.0, -0.01])  # and it still works
        assert wait_until(lambda: abs(be.observe()[2] - (x[2] - 0.01)) < 2e-3)


def test_a_joint_jump_is_refused(server):
    with backend(server, max_joint_step=1.0) as be:
        be.home()
        with pytest.raises(BackendError, match="moves a joint by"):
            be.command(be.observe() + [0.0, -0.08, -0.05])


def test_a_frozen_robot_is_a_timeout_not_a_hang(server):
    """The network stalls without an error (streams alive, nothing answers): the call's timeout."""
    be = backend(server, timeout=1.0)
    be.connect()
    try:
        with server.lock:  # the server's handlers all wait for this
            t0 = time.monotonic()
            with pytest.raises(BackendError, match="did not return within 1 s"):
                be.observe()
            assert time.monotonic() - t0 < 2.0
        with pytest.raises(BackendError, match="never returned"):
            be.observe()  # and it stays refused: the robot is suspect
    finally:
        be.close()


# --- recording with a simulated person ----------------------------------------------------------
def person_letters(letters="ab", steps=100):
    ds = load_dataset("builtin").first_per_class()
    return np.stack([ds.trajectories[ds.classes.index(c)] for c in letters]).astype(float)


def test_record_follows_the_person_at_20_hz(server, tmp_path):
    ref = person_letters("ab")
    server.set_person(Person(ref, variation="none", delay=0.0))
    stamps = []
    # the rehearsal hands the person the letter being recorded (its path at the steps
    # recorded): the first 30 steps of each, so the hand keeps a person's pace
    first30 = Dataset(ref[:, :30], list("ab"), 0.05, {"source": "test"})
    with backend(server) as be:
        res = record(
            be,
            "ab",
            steps=30,
            out=tmp_path / "rec.npz",
            person_draws=first30,
            options=RecordOptions(on_step=lambda t, x: stamps.append(time.perf_counter())),
        )
    ds = load_dataset(tmp_path / "rec.npz")
    assert ds.labels == ["a", "b"] and ds.trajectories.shape == (2, 30, 3)
    assert res.recorded == ["a", "b"]
    # what was recorded is where the person took the arm: every recorded point lies on the
    # person's path (nearest point of it; the real-time server's timing wanders on a loaded
    # machine, so the comparison is spatial), and the recording moved along that path
    for k in range(2):
        rec = ds.trajectories[k, 10:]
        d = np.linalg.norm(rec[:, None] - ref[k][None, :40], axis=2).min(axis=1)
        assert d.mean() < 0.01, d.mean()
        assert np.linalg.norm(rec[-1] - rec[0]) > 0.01
    # drift-free 20 Hz pacing (Backend.tick): the mean period of each letter is 50 ms
    per = np.diff(np.array(stamps).reshape(2, 30), axis=1)
    rate = 1.0 / per.mean()
    assert abs(rate - 20.0) < 2.0, rate
    print(f"achieved recording rate {rate:.2f} Hz, worst period {per.max() * 1e3:.1f} ms")


def stop_after(srv, when):
    """A callback that stops ``srv`` (in another thread, like a robot losing power) when ``when(*args)``."""
    state = {"t": None}

    def cb(*args):
        if state["t"] is None and when(*args):
            state["t"] = time.monotonic()
            threading.Thread(target=srv.stop, daemon=True).start()

    return cb, state


def test_server_stopped_mid_recording(server, tmp_path):
    server.set_person(Person(person_letters("abc"), variation="none"))
    letters = []
    cb, state = stop_after(server, lambda t, x: len(letters) == 2 and t == 5)
    be = backend(server)
    with pytest.raises(BackendError, match="lost the connection"):
        with be:
            hooks = RecordOptions(on_step=cb, on_letter=lambda l, k: letters.append(l))
            record(be, "abc", steps=20, out=tmp_path / "rec.npz", options=hooks)
    lost_after = time.monotonic() - state["t"]
    assert lost_after < 3.0, lost_after  # a clear error within seconds, no hang
    ds = load_dataset(tmp_path / "rec.npz")  # the finished letter is kept
    assert ds.labels == ["a"] and ds.trajectories.shape == (1, 20, 3)
    print(f"lost connection detected {lost_after:.2f} s after the server stopped")
    # the robot comes back (same port): the same backend reconnects and resumes the recording
    srv = ReachySimServer(port=server.port, person=Person(person_letters("bc"), variation="none"))
    srv.start()
    try:
        with be:
            res = record(be, "abc", steps=20, out=tmp_path / "rec.npz")
        assert res.skipped == ["a"] and res.recorded == ["b", "c"]
        assert load_dataset(tmp_path / "rec.npz").labels == ["a", "b", "c"]
    finally:
        srv.stop()


def test_a_recording_resumed_against_a_restarted_server_gets_new_takes(server, tmp_path):
    """The rehearsal person varies a take by its index in the file (sent with the letter asked
    for), so a fresh person (a restarted server) resuming a file does not draw its first variation
    again; a take index that is not one is refused."""
    import grpc

    class Person_(Person):  # which variation (seed) each compliant period drew
        def begin(self):
            super().begin()
            self.drawn = [*getattr(self, "drawn", []), self.seed + self.count - 1]

    firsts = []
    for repeats in (1, 2):  # the second: a fresh person, as after a restart, resumes the file
        server.set_person(Person_(person_letters("a"), variation="high", delay=0.0))
        with backend(server) as be:
            record(be, "a", steps=20, out=tmp_path / "rec.npz", options=RecordOptions(repeats=repeats))
        firsts.append(server.person.drawn[0])  # the take (then the close's release)
    assert firsts == [0, 1] and len(load_dataset(tmp_path / "rec.npz")) == 2  # it drew 0 again before
    with grpc.insecure_channel(f"127.0.0.1:{server.port}") as ch:
        from cernet_backends.reachy import REHEARSAL_DRAW, REHEARSAL_SERVICE

        call = ch.unary_unary(f"/{REHEARSAL_SERVICE}/{REHEARSAL_DRAW}", lambda d: json.dumps(d).encode(), json.loads)
        for bad in (-1, 1.5, "2", True):
            with pytest.raises(grpc.RpcError, match="a take is an index"):
                call({"trajectory": [[0.3, 0.2, -0.4]] * 3, "take": bad}, timeout=2)


# --- through the command line ---------------------------------------------------------------------
def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def opts(srv):
    return ["-o", "host=127.0.0.1", "-o", f"port={srv.port}", "-o", "home_duration=0.3", "-o", "release_s=0.1", "-o", "timeout=2"]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A small model (preset A, 60 epochs at lr 3e-2, ~5 s) of two 50-step letters: its
    predictions stay on the letters, enough to drive the arm."""
    tmp = tmp_path_factory.mktemp("reachy_model")
    src = load_dataset("builtin").select(["a", "b"]).first_per_class()
    t_old, t_new = np.linspace(0, 1, src.steps), np.linspace(0, 1, 50)
    short = np.stack([np.stack([np.interp(t_new, t_old, tr[:, d]) for d in range(3)], 1) for tr in src.trajectories])
    save_dataset(Dataset(short, src.labels, 0.05, {"source": "test"}), tmp / "ab50.npz")
    r = cli(
        "train", "--data", tmp / "ab50.npz", "--preset", "A", "--seeds", 1, "--epochs", 60, "--lr", 3e-2, "--out", tmp / "run"
    )
    assert r.exit_code == 0, r.output
    return tmp / "run"


def _nearest_builtin_letter(take: np.ndarray) -> str:
    from cernet_cli.data.truth import truth_array
    from cernet_cli.metrics.dtw import dtw_score

    ref = load_dataset("builtin").first_per_class()
    refs = truth_array(ref, ref.classes, len(take))
    return ref.classes[int(np.argmin([dtw_score(take, r) for r in refs]))]


def test_rehearsal_records_the_letter_asked_for_after_a_generate(server, model, tmp_path):
    """Issue 26: serve with a person drawing abc, generate against it (its close makes the arm
    compliant: a compliant period that is no recording), then record ab: each take is the letter
    its label says (DTW-nearest built-in letter), not the person's next one in line."""
    server.set_person(Person(person_letters("abc"), variation="low", delay=0.0))
    r = cli(
        "generate",
        "--model",
        model,
        "--backend",
        "reachy",
        *opts(server),
        "--letters",
        "ab",
        "--steps",
        20,
        "--out",
        tmp_path / "gen",
    )
    assert r.exit_code == 0, r.output
    assert wait_until(lambda: server.person.count >= 1)  # generate's release began a compliant period
    r = cli("record", "--backend", "reachy", *opts(server), "--letters", "ab", "--countdown", 0, "--out", tmp_path / "rec")
    assert r.exit_code == 0, r.output
    ds = load_dataset(tmp_path / "rec" / "demonstrations.npz")
    assert ds.labels == ["a", "b"]
    assert [_nearest_builtin_letter(t) for t in ds.trajectories] == ["a", "b"]
    assert server.counts["RehearsalDraw"] >= 3  # the probe at connect, then one per letter


def test_a_real_robot_has_no_rehearsal_person(server, monkeypatch):
    """Without the rehearsal service (a real Reachy answers UNIMPLEMENTED), or without a person,
    the backend is no demonstrator: `record` then waits for a real person as before."""
    import grpc

    from cernet_backends.reachy import server as S

    with backend(server) as be:  # the fixture's server has no person
        assert be.features.can_demonstrate is False
    server.set_person(Person(person_letters("a"), variation="none"))
    with backend(server) as be:
        assert be.features.can_demonstrate is True
    monkeypatch.setattr(S, "rehearsal_handler", lambda sim: grpc.method_handlers_generic_handler("other", {}))
    plain = ReachySimServer(port=0, person=Person(person_letters("a")))  # the SDK's services only
    plain.start()
    try:
        with backend(plain) as be:
            assert be.features.can_demonstrate is False
    finally:
        plain.stop()


def test_cli_record(server, tmp_path):
    server.set_person(Person(person_letters("ab"), variation="none"))
    r = cli(
        "record",
        "--backend",
        "reachy",
        *opts(server),
        "--letters",
        "ab",
        "--steps",
        20,
        "--countdown",
        0,
        "--out",
        tmp_path / "rec",
        "--json",
        tmp_path / "rec.json",
    )
    assert r.exit_code == 0, r.output
    ds = load_dataset(tmp_path / "rec" / "demonstrations.npz")
    assert ds.labels == ["a", "b"] and ds.trajectories.shape == (2, 20, 3)
    assert ds.metadata["robot"] == "reachy"
    assert json.loads((tmp_path / "rec.json").read_text())["recorded"] == ["a", "b"]
    # resume: a second run records nothing new
    r = cli(
        "record",
        "--backend",
        "reachy",
        *opts(server),
        "--letters",
        "ab",
        "--steps",
        20,
        "--countdown",
        0,
        "--out",
        tmp_path / "rec",
    )
    assert r.exit_code == 0 and "skipped: ab" in r.output, r.output


def test_cli_record_server_lost(server, tmp_path):
    server.set_person(Person(person_letters("ab"), variation="none"))
    # the server dies 1.5 s into the second letter's 20-step (1 s) recording... of 3 letters
    import cernet_cli.experiments.record as recording

    orig = recording.record_one
    calls = {"n": 0}

    def record_one(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            threading.Timer(1.0, server.stop).start()  # during its home move / sampling
        return orig(*a, **k)

    recording.record_one = record_one
    try:
        t0 = time.monotonic()
        r = cli(
            "record",
            "--backend",
            "reachy",
            *opts(server),
            "--letters",
            "abc",
            "--steps",
            20,
            "--countdown",
            0,
            "--out",
            tmp_path / "rec",
        )
    finally:
        recording.record_one = orig
    assert r.exit_code == 2, r.output
    assert "lost the connection to the Reachy" in r.output
    assert time.monotonic() - t0 < 15
    assert load_dataset(tmp_path / "rec" / "demonstrations.npz").labels == ["a"]


def test_cli_generate(server, model, tmp_path):
    r = cli(
        "generate",
        "--model",
        model,
        "--backend",
        "reachy",
        *opts(server),
        "--letters",
        "ab",
        "--steps",
        30,
        "--out",
        tmp_path / "gen",
        "--json",
        tmp_path / "gen.json",
    )
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "gen.json").read_text())
    assert s["backend"] == "reachy" and s["letters"] == ["a", "b"] and not s["interrupted"]
    gen = np.load(tmp_path / "gen" / "steps.npz")
    obs, cmd = gen["observed"], gen["commands"]
    assert obs.shape == (2, 30, 3) and np.all(np.isfinite(obs))
    # measured, not commanded: the observation lags the command but tracks it
    assert np.abs(obs - cmd).max() > 1e-4
    assert np.linalg.norm(obs[:, 5:] - cmd[:, 4:-1], axis=2).mean() < 0.01
    assert server.counts["ComputeArmIK"] >= 60  # one IK per generated step at least


def test_server_stopped_mid_generation(server, model, tmp_path):
    import cernet_cli.experiments.generate as generation
    from cernet_cli.model.memory import load_model

    mem = load_model(model)
    cb, state = stop_after(server, lambda label, t, rec: label == "b" and t == 10)
    be = backend(server)
    with pytest.raises(BackendError, match="lost the connection"):
        with be:
            generation.generate(mem, be, ["a", "b"], steps=20, options=generation.LiveOptions(on_step=cb))
    lost_after = time.monotonic() - state["t"]
    assert lost_after < 3.0, lost_after
    print(f"lost connection detected {lost_after:.2f} s after the server stopped")


def test_cli_generate_server_lost(server, model, tmp_path):
    threading.Timer(2.5, server.stop).start()  # during the first letter
    t0 = time.monotonic()
    r = cli("generate", "--model", model, "--backend", "reachy", *opts(server), "--letters", "ab", "--out", tmp_path / "gen")
    assert r.exit_code == 2, r.output
    assert "lost the connection to the Reachy" in r.output
    assert time.monotonic() - t0 < 12
    steps = np.load(tmp_path / "gen" / "steps.npz")  # what was measured before the loss is on disk
    assert steps["steps_done"][0] > 0 and "saved in" in r.output


@pytest.mark.slow
def test_cli_perturb(server, model, tmp_path):
    r = cli(
        "perturb",
        "--model",
        model,
        "--backend",
        "reachy",
        *opts(server),
        "--letters",
        "a",
        "--kind",
        "offset",
        "--start",
        20,
        "--end",
        25,
        "--no-open-loop",
        "--out",
        tmp_path / "p",
        "--json",
        tmp_path / "p.json",
    )
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "p.json").read_text())
    assert s["backend"] == "reachy" if "backend" in s else True
    assert "a" in json.dumps(s)


def test_perturb_push_is_refused(server, model):
    r = cli(
        "perturb",
        "--model",
        model,
        "--backend",
        "reachy",
        *opts(server),
        "--letters",
        "a",
        "--kind",
        "push",
        "--start",
        20,
        "--end",
        25,
        "--no-open-loop",
    )
    assert r.exit_code == 2 and "cannot be pushed" in r.output, r.output


def test_cli_infer_live(server, model, tmp_path):
    """`cernet infer --backend reachy`: the arm is compliant, a (simulated) person draws 'a', the
    measured tip goes to the recogniser at 20 Hz, the arm is stiffened after."""
    ab = load_dataset(model.parent / "ab50.npz")
    server.set_person(Person(ab.trajectories[:1], variation="none", delay=0.0))
    r = cli(
        "infer",
        "--model",
        model,
        "--backend",
        "reachy",
        *opts(server),
        "--letters",
        "a",
        "--iters",
        2,
        "--window",
        10,
        "--out",
        tmp_path / "inf",
        "--json",
        tmp_path / "inf.json",
    )
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "inf.json").read_text())
    assert s["backend"] == "reachy" and s["steps"] == 50 and s["top1"] in ("a", "b")
    obs = np.load(tmp_path / "inf" / "live.npz")["observed"]
    assert obs.shape == (50, 3)
    # what was observed is the person's letter (passive observation of the compliant arm)
    # (spatially: the real-time simulator's timing wanders on a loaded machine)
    d = np.linalg.norm(obs[10:, None] - ab.trajectories[0][None], axis=2).min(axis=1)
    assert d.mean() < 0.015, d.mean()
    assert np.ptp(obs, axis=0).max() > 0.05
    # made compliant twice: for the trial, and by the release on close (on_close=release), which
    # reaches the server asynchronously
    assert wait_until(lambda: server.person.count == 2), server.person.count
    assert wait_until(lambda: server.arm.compliant)


def test_cli_infer_server_lost(server, model, tmp_path):
    threading.Timer(2.0, server.stop).start()  # during the live trial
    t0 = time.monotonic()
    r = cli("infer", "--model", model, "--backend", "reachy", *opts(server), "--letters", "a", "--iters", 2, "--window", 10)
    assert r.exit_code == 2, r.output
    assert "lost the connection to the Reachy" in r.output
    assert time.monotonic() - t0 < 10
