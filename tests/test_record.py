"""`record` on the sim backend: the real-robot code path, atomic per-letter saves, resume."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cernet_backends.sim import SimBackend
from cernet_cli.cli import app
from cernet_cli.data.dataset import Dataset, DatasetError, load_dataset
from cernet_cli.experiments.record import RecordOptions, record, resolve_out
from cernet_cli.robot.backend import Backend, BackendError, Features
from cernet_cli.robot.loop import session


def _reference():
    t = np.linspace(0, 1, 100)[:, None]
    base = np.array([0.3, 0.2, -0.4])
    trajs = [base + np.hstack([0.08 * t, 0.03 * np.sin(6 * t * (k + 1)), 0 * t]) for k in range(4)]
    return Dataset(np.stack(trajs), list("abcd"))


def test_record_follows_the_reference_through_the_arm(tmp_path):
    ref = _reference()
    with session(SimBackend(variation="none")) as b:
        res = record(b, "ab", out=tmp_path, person_draws=ref)
    ds = load_dataset(tmp_path / "demonstrations.npz")
    assert ds.labels == ["a", "b"] and ds.trajectories.shape == (2, 100, 3)
    assert np.abs(ds.trajectories - ref.trajectories[:2]).max() < 2e-3
    assert ds.metadata["robot"] == "sim" and abs(ds.dt - 0.05) < 1e-12
    assert res.recorded == ["a", "b"] and not res.interrupted
    with session(SimBackend(variation="human", seed=1)) as b:
        varied = record(b, "a", person_draws=ref).dataset
    assert 1e-3 < np.abs(varied.trajectories[0] - ref.trajectories[0]).max() < 0.15


def test_interrupted_session_keeps_finished_letters_and_resumes(tmp_path):
    ref = _reference()
    calls = []

    def on_step(t, x):
        calls.append(t)
        if len(calls) == 250:  # during the third letter
            raise KeyboardInterrupt

    b = SimBackend()
    with session(b):
        res = record(b, "abcd", out=tmp_path / "demo.npz", person_draws=ref, options=RecordOptions(on_step=on_step))
    assert res.interrupted and res.recorded == ["a", "b"]
    assert not b.arm.compliant  # stiffened after the interruption
    assert load_dataset(tmp_path / "demo.npz").labels == ["a", "b"]
    with session(SimBackend()) as b:
        res2 = record(b, "abcd", out=tmp_path / "demo.npz", person_draws=ref, options=RecordOptions(repeats=2))
    assert res2.skipped == [] and res2.recorded == list("abcd")
    ds = load_dataset(tmp_path / "demo.npz")
    assert sorted(ds.labels) == sorted("aabbccdd")


def test_a_resumed_recording_goes_on_with_new_takes_of_the_person(tmp_path):
    """The simulated person varies each take of a file by the take's index in it: a session that
    resumes a file does not replay the takes on disk (it did: seeds restarted at each session, so
    `--repeats 4` after `--repeats 2` gave the first letter's two takes twice), and a recording
    interrupted between letters and resumed is the one an uninterrupted session records."""
    ref = _reference()
    one = tmp_path / "one.npz"
    with session(SimBackend(seed=3, noise=0.0)) as b:
        record(b, "ab", out=one, person_draws=ref, options=RecordOptions(repeats=2))
    split = tmp_path / "split.npz"
    with session(SimBackend(seed=3, noise=0.0)) as b:
        record(b, "a", out=split, person_draws=ref, options=RecordOptions(repeats=2))
    with session(SimBackend(seed=3, noise=0.0)) as b:
        record(b, "ab", out=split, person_draws=ref, options=RecordOptions(repeats=2))
    a, c = load_dataset(one), load_dataset(split)
    assert a.labels == c.labels == list("aabb") and np.array_equal(a.trajectories, c.trajectories)
    with session(SimBackend(seed=3, noise=0.0)) as b:
        record(b, "ab", out=one, person_draws=ref, options=RecordOptions(repeats=4))
    ds = load_dataset(one)
    assert sorted(ds.labels) == sorted("aaaabbbb") and np.array_equal(ds.trajectories[:4], a.trajectories)
    x = ds.trajectories
    gaps = [np.abs(x[i] - x[j]).max() for i in range(len(x)) for j in range(i) if ds.labels[i] == ds.labels[j]]
    assert min(gaps) > 1e-3  # every take of a letter is its own


def test_errors(tmp_path):
    with session(SimBackend()) as b:
        with pytest.raises(DatasetError, match="no letter"):
            record(b, "az", person_draws=_reference())
    with pytest.raises(DatasetError, match="folder or a .npz"):
        resolve_out(tmp_path / "x.csv")

    class Stiff(Backend):
        name = "stiff"
        features = Features(can_compliant=False)

        def connect(self): ...
        def observe(self):
            return np.zeros(3)

        def command(self, t): ...
        def close(self): ...

    with pytest.raises(BackendError, match="cannot be made compliant"):
        record(Stiff(), "a")


def test_cli_record_and_backends(tmp_path):
    ref = tmp_path / "ref.npz"
    from cernet_cli.data.dataset import save_dataset

    save_dataset(_reference(), ref)
    r = CliRunner().invoke(
        app,
        [
            "record",
            "--backend",
            "sim",
            "--letters",
            "abc",
            "--out",
            str(tmp_path / "rec"),
            "--person-draws",
            str(ref),
            "-o",
            "variation=low",
            "--json",
            str(tmp_path / "s.json"),
        ],
    )
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["recorded"] == list("abc") and s["trajectories"] == 3
    r = CliRunner().invoke(app, ["record", "--backend", "nope", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "unknown backend" in r.output
    r = CliRunner().invoke(app, ["backends", "--json", str(tmp_path / "b.json")])
    assert r.exit_code == 0, r.output
    rows = {b["name"]: b for b in json.loads((tmp_path / "b.json").read_text())["backends"]}
    assert rows["sim"]["usable"] and rows["sim"]["features"]["can_push"]
    assert {"lag", "noise", "variation"} <= {o["name"] for o in rows["sim"]["options"]}


class _Hand(Backend):
    """A compliant arm in simulated time; ``moves[k]``: whether anyone moves it during take k."""

    name = "hand"
    features = Features(simulated=True)

    def __init__(self, moves=(), **opts):
        super().__init__(**opts)
        self.moves, self.takes, self.t = list(moves), -1, 0

    def connect(self): ...
    def command(self, t): ...
    def close(self): ...

    def set_compliant(self, on):
        if on:
            self.takes += 1
            self.t = 0

    def tick(self):
        self.t += 1

    def observe(self):
        moving = self.takes < len(self.moves) and self.moves[self.takes]
        return np.array([0.3 + (0.001 * self.t if moving else 0.0), 0.2, -0.4])


def test_a_take_that_never_moved_is_refused_said_and_asked_again(tmp_path):
    said = []
    opts = RecordOptions(on_refused=lambda l, why: said.append((l, why)))
    res = record(_Hand([False, True]), "a", steps=40, out=tmp_path, options=opts)
    assert res.recorded == ["a"] and len(said) == 1 and said[0][0] == "a"
    assert "spans 0.0 cm, under the 1 cm floor" in said[0][1] and "asking again (1/2)" in said[0][1]
    ds = load_dataset(tmp_path / "demonstrations.npz")
    assert len(ds) == 1 and np.ptp(ds.trajectories[0][:, 0]) > 0.03  # the second take, the one that moved
    said.clear()
    with pytest.raises(DatasetError, match="3 takes of 'b' in a row moved less than 1 cm"):
        opts = RecordOptions(on_refused=lambda l, why: said.append(why))
        record(_Hand([True]), "ab", steps=40, out=tmp_path / "still.npz", options=opts)
    assert len(said) == 2
    assert load_dataset(tmp_path / "still.npz").labels == ["a"]  # the finished letter is kept, no 'b' of nothing


def test_cli_record_refuses_a_still_arm_and_leaves_no_lock(tmp_path, monkeypatch):
    import cernet_cli.robot.registry as R
    from cernet_cli.robot.registry import BackendEntry

    class _EP:
        def load(self):
            return _Hand

    real = R.discover()
    monkeypatch.setattr(R, "discover", lambda: {**real, "hand": BackendEntry("hand", "x:Hand", None, _EP())})
    r = CliRunner().invoke(
        app, ["record", "--backend", "hand", "--letters", "a", "--steps", "20", "--out", str(tmp_path / "still")]
    )
    assert r.exit_code != 0 and "refused" in r.output and "3 takes of 'a' in a row" in r.output, r.output
    assert "trajectories" not in r.output  # nothing claimed as recorded
    assert not (tmp_path / "still" / ".demonstrations.npz.lock").exists()
    r = CliRunner().invoke(
        app, ["record", "--backend", "sim", "--letters", "ab", "--steps", "20", "--out", str(tmp_path / "rec")]
    )
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "rec").iterdir()) == ["demonstrations.npz"]  # no .lock left behind


def test_cernet_backends_shows_each_options_default_and_help():
    r = CliRunner().invoke(app, ["backends"], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    assert "backend options" in r.output
    row = next(line for line in r.output.splitlines() if " variation " in line and "demonstrator variation" in line)
    assert "human" in row and "none|low|human|high or a gain" in row  # default and help on one line
    assert any(" realtime " in line and " false " in line and "20 Hz" in line for line in r.output.splitlines())
    assert "variation=human" in r.output  # the summary names defaults too


def test_record_takes_its_settings_as_one_options_object():
    """record(..., options=RecordOptions(...)) is the one way in: the options' hooks and repeats
    drive the recording, a keyword of a field is refused (no second, keyword form), and None is
    all the defaults."""
    ref = _reference()
    letters = []
    opts = RecordOptions(repeats=2, on_letter=lambda l, k: letters.append((l, k)))
    with session(SimBackend(variation="none")) as b:
        got = record(b, "ab", steps=20, person_draws=ref, options=opts)
    assert letters == [("a", 0), ("a", 1), ("b", 0), ("b", 1)]
    assert got.dataset.labels == list("aabb")
    with session(SimBackend(variation="none")) as b:
        default = record(b, "ab", steps=20, person_draws=ref)
    assert default.dataset.labels == list("ab")  # RecordOptions(): one take a letter
    with pytest.raises(TypeError, match="repeats"):
        record(SimBackend(), "a", repeats=2)
    with pytest.raises(TypeError, match="RecordOptions"):
        record(SimBackend(), "a", options={"repeats": 2})


@pytest.mark.parametrize(
    "field, value, said",
    [
        ("repeats", 0, "repeats must be in 1.., got 0"),
        ("repeats", 1.5, "repeats must be a whole number"),
        ("resume", "yes", "resume must be true or false"),
        ("min_extent", -0.01, "min_extent must be in 0"),
        ("min_extent", float("nan"), "min_extent must be a number"),
        ("metadata", ["robot"], "metadata must be a table/object"),
        ("on_saved", "print", "on_saved must be a function or None"),
        ("countdown", 3, "countdown must be a function or None"),
    ],
)
def test_record_options_are_checked_once_when_built(field, value, said):
    with pytest.raises(DatasetError, match=f"RecordOptions: {said}"):
        RecordOptions(**{field: value})


def test_record_options_keep_a_numpy_count_as_an_int():
    o = RecordOptions(repeats=np.int64(3), metadata={"who": "me"}, min_extent=0)
    assert o.repeats == 3 and type(o.repeats) is int and o.metadata == {"who": "me"}
