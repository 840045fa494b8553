"""Every file cernet reads goes through cernet_cli.readers: hostile files (deep, NaN, huge, wrong
types, FIFOs, zip bombs, paths out of their folder) give one line and exit 2, never a traceback or
a hang.  A property-based part (hypothesis) feeds generated hostile JSON/TOML/npz/LeRobot folders
to every reader through the CLI; the rest are the regressions of issue 27, one per case."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import toy_dataset
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cernet_cli import readers
from cernet_cli.cli import app
from cernet_cli.data.dataset import Dataset, DatasetError, load_dataset, save_dataset
from cernet_cli.data.lerobot import LeRobotError, export_lerobot, import_lerobot

ROOT = Path(__file__).resolve().parents[1]
HYPO = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def cli(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def refused(r, *needles) -> str:
    """Exit 2, one line ``error: ...`` naming ``needles``, no traceback."""
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output
    lines = [line for line in r.output.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in " ".join(r.output.split()), r.output
    return lines[0]


def calm(r) -> None:
    """Exit 0 or one error line with exit 2; never a traceback (the property for any input)."""
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.exit_code in (0, 2), r.output
    assert "Traceback" not in r.output
    if r.exit_code == 2 and "Usage:" not in r.output:
        assert len([line for line in r.output.splitlines() if line.startswith("error:")]) == 1, r.output


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from cernet_cli.training.config import TrainConfig
    from cernet_cli.training.loop import train

    d = tmp_path_factory.mktemp("model")
    train(TrainConfig(preset="A", epochs=2, save_every=None), toy_dataset(3, 30), out=d / "m")
    return d / "m"


@pytest.fixture(scope="module")
def lerobot(tmp_path_factory):
    return export_lerobot(toy_dataset(3, 30), tmp_path_factory.mktemp("lr") / "lr")


# --- generated hostile values --------------------------------------------------------------------
DEEP = st.integers(33, 5000).map(lambda n: "[" * n + "]" * n) | st.integers(33, 5000).map(lambda n: '{"a": ' * n + "1" + "}" * n)
NONFINITE = st.sampled_from(["NaN", "Infinity", "-Infinity", "1e400", "-1e999"])
HUGE_INT = st.integers(19, 4000).map(lambda n: "9" * n)
HOSTILE_TEXT = DEEP | NONFINITE.map(lambda t: '{"a": %s}' % t) | HUGE_INT.map(lambda t: '{"a": %s}' % t)
ANY_VALUE = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(alphabet="[]/ab{}:. \x00", max_size=12),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=8,
)


def _paths(doc, prefix=()):
    """Every key path into a JSON-like document."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


def _mutated(doc, data, nested: str | None = None):
    """A deep copy of ``doc`` with one value (chosen by hypothesis) replaced by a hostile one, or
    the whole document replaced by hostile text; -> the JSON text."""
    choice = data.draw(st.integers(0, 3))
    if choice == 0:
        return data.draw(HOSTILE_TEXT)
    doc = json.loads(json.dumps(doc))
    paths = list(_paths(doc))
    path = data.draw(st.sampled_from(paths))
    target = doc
    for k in path[:-1]:
        target = target[k]
    value = data.draw(ANY_VALUE) if choice < 3 else json.loads("[" * 40 + "]" * 40)
    target[path[-1]] = value
    return json.dumps(doc, allow_nan=True)


# --- the property: every reader, generated hostile files, via the CLI ------------------------------
@HYPO
@given(data=st.data())
def test_property_seed_config(model, tmp_path, data):
    run = tmp_path / "m"
    shutil.copytree(model, run, dirs_exist_ok=True)
    cfg = json.loads((model / "seed_00.json").read_text())
    (run / "seed_00.json").write_text(_mutated(cfg, data))
    (run / "run.json").write_text(data.draw(HOSTILE_TEXT | st.just((model / "run.json").read_text())))
    calm(cli("generate", "--model", run, "--letters", "a", "--steps", 2, "--out", tmp_path / "g"))


@HYPO
@given(data=st.data())
def test_property_npz_metadata_and_archives(tmp_path, data):
    ds = toy_dataset(2, 10)
    path = tmp_path / "d.npz"
    kind = data.draw(st.integers(0, 2))
    if kind == 0:  # hostile metadata JSON inside a valid archive
        np.savez(
            path,
            trajectories=ds.trajectories,
            labels=np.array(ds.labels),
            dt=np.float64(0.05),
            metadata=np.array(_mutated({"source": "x", "robot": "r"}, data)),
        )
    elif kind == 1:  # bytes that start like a zip
        path.write_bytes(b"PK\x03\x04" + data.draw(st.binary(max_size=300)))
    else:  # a real archive, truncated
        save_dataset(ds, path)
        raw = path.read_bytes()
        path.write_bytes(raw[: data.draw(st.integers(4, len(raw) - 1))])
    calm(cli("data", "info", path))


@HYPO
@given(data=st.data())
def test_property_resume_state(tmp_path, data):
    out = tmp_path / "run"
    out.mkdir(exist_ok=True)
    doc = {"format": "cernet-resume/1", "epoch": 1, "meta": {"adam_step": 1.0, "wall_s": 0.5}, "settings": {"a": 1}}
    (out / "resume.json").write_text(_mutated(doc, data))
    r = cli("train", "--data", "builtin", "--preset", "A", "--epochs", 2, "--resume", "--out", out)
    calm(r)
    assert r.exit_code == 2  # never resumed from a tampered state


@HYPO
@given(data=st.data())
def test_property_lerobot_metadata(lerobot, tmp_path, data):
    root = tmp_path / "lr"
    shutil.copytree(lerobot, root, dirs_exist_ok=True)
    info = json.loads((lerobot / "meta" / "info.json").read_text())
    (root / "meta" / "info.json").write_text(_mutated(info, data))
    calm(cli("data", "import", root, "--out", tmp_path / "x.npz"))


@HYPO
@given(data=st.data())
def test_property_lerobot_v21_jsonl(lerobot, tmp_path, data):
    root = _v21(lerobot, tmp_path / "v21")
    which = data.draw(st.sampled_from(["episodes.jsonl", "tasks.jsonl"]))
    lines = (root / "meta" / which).read_text().splitlines()
    i = data.draw(st.integers(0, len(lines) - 1))
    lines[i] = _mutated(json.loads(lines[i]), data)
    (root / "meta" / which).write_text("\n".join(lines) + "\n")
    calm(cli("data", "import", root, "--out", tmp_path / "x.npz"))


def _toml(v) -> str:
    """A TOML literal of a JSON-like value (only what TOML can hold; None -> a string)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(str(v), repr(v))
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml(x)}" for k, x in v.items()) + "}"
    return json.dumps(str(v))


JOINT_KEYS = ("id", "zero_offset_deg", "direction", "limits_deg", "protocol", "home_deg")


@HYPO
@given(key=st.sampled_from(("urdf", "tip_frame", "baudrate", "max_step", "workspace") + JOINT_KEYS), value=ANY_VALUE)
def test_property_joint_map(tmp_path, key, value):
    text = (ROOT / "backends/dynamixel/configs/small_arm.toml").read_text()
    urdf = ROOT / "backends/dynamixel/configs"
    lines = []
    for line in text.splitlines():
        k = line.split("=")[0].strip()
        if k == key:
            line = f"{key} = {_toml(value)}"
        elif k == "urdf" and key != "urdf":
            line = f"urdf = {json.dumps(str(urdf / line.split('=')[1].split('#')[0].strip().strip(chr(34))))}"
        lines.append(line)
    path = tmp_path / "arm.toml"
    path.write_text("\n".join(lines) + "\n")
    from cernet_backends.dynamixel.config import load_config
    from cernet_cli.robot.backend import BackendError

    try:
        load_config(path)
    except BackendError as e:
        assert "\n" not in str(e)


@HYPO
@given(
    text=HOSTILE_TEXT.map(lambda t: "a = " + t.replace("{", "[").replace("}", "]").replace('"a": ', ""))
    | NONFINITE.map(lambda t: f"lr = {t.lower().replace('infinity', 'inf')}"),
    engine=st.just("local"),
)
def test_property_sweep_grid(tmp_path, text, engine):
    grid = tmp_path / "grid.toml"
    grid.write_text(text + "\n")
    r = cli("sweep", "--grid", grid, "--engine", engine, "--out", tmp_path / "sw")
    calm(r)
    assert r.exit_code == 2


def _v21(lerobot: Path, root: Path) -> Path:
    """A v2.1 folder (jsonl metadata, one data file per episode) from the v3.0 export."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    if root.exists():
        shutil.rmtree(root)
    (root / "meta").mkdir(parents=True)
    info = json.loads((lerobot / "meta" / "info.json").read_text())
    info.update(codebase_version="v2.1", data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet")
    (root / "meta" / "info.json").write_text(json.dumps(info))
    t = pq.read_table(lerobot / "data/chunk-000/file-000.parquet")
    eps = sorted(set(t["episode_index"].to_pylist()))
    tasks = pq.read_table(lerobot / "meta/tasks.parquet").to_pylist()
    (root / "meta/tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": d["task_index"], "task": d["task"]}) + "\n" for d in tasks)
    )
    lines = []
    for e in eps:
        part = t.filter(pc.equal(t["episode_index"], e))
        p = root / f"data/chunk-000/episode_{e:06d}.parquet"
        p.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(part, p)
        lines.append(
            json.dumps({"episode_index": e, "tasks": [tasks[part["task_index"][0].as_py()]["task"]], "length": part.num_rows})
        )
    (root / "meta/episodes.jsonl").write_text("\n".join(lines) + "\n")
    return root


# --- readers, unit by unit -----------------------------------------------------------------------
def test_read_json_limits(tmp_path):
    p = tmp_path / "x.json"
    for text, match in [
        ("[" * 100_000 + "]" * 100_000, "nested more than"),
        ('{"a": NaN}', "not valid JSON"),
        ('{"a": 1e400}', "NaN or infinity"),
        ('{"a": ' + "9" * 30 + "}", "larger than"),
        ('{"a": ' + "9" * 5000 + "}", "not valid JSON"),
        ("[1]", "not a JSON object"),
        (b"\xff\xfe", "not UTF-8"),
    ]:
        p.write_bytes(text if isinstance(text, bytes) else text.encode())
        with pytest.raises(readers.ReadError, match=match):
            readers.read_json(p)
    p.write_text('{"a": [1, 2.5, "x"]}')
    assert readers.read_json(p) == {"a": [1, 2.5, "x"]}
    p.write_text("x" * 100)
    with pytest.raises(readers.ReadError, match="more than"):
        readers.read_json(p, limit=50)


def test_fifo_and_device_refused_without_blocking(tmp_path):
    """A FIFO with no writer blocks open(); the readers decide from stat.  Run in a child so that a
    regression is a failed (timed-out) child, not a hung test run."""
    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    code = (
        f"from cernet_cli import readers\n"
        f"for f in (readers.read_json, readers.read_toml, readers.check_archive, readers.check_regular):\n"
        f"    for p in ({str(fifo)!r}, '/dev/zero'):\n"
        f"        try: f(p)\n"
        f"        except readers.ReadError as e: print(e)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])},
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("not a regular file") == 8, r.stdout


def test_fifo_as_every_cli_input(model, tmp_path):
    """sweep --grid, data import --urdf, resume.json, resume.safetensors, recognition.json, a
    dataset: each a FIFO -> one line, exit 2 (or ignored, for the optional calibration)."""
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    refused(cli("sweep", "--grid", fifo, "--engine", "local", "--out", tmp_path / "sw"), "not a regular file")
    refused(cli("data", "info", fifo), "not a regular file")
    out = tmp_path / "run"
    out.mkdir()
    os.mkfifo(out / "resume.json")
    refused(cli("train", "--data", "builtin", "--preset", "A", "--epochs", 2, "--resume", "--out", out), "not a regular file")
    os.unlink(out / "resume.json")
    (out / "resume.json").write_text(json.dumps({"format": "cernet-resume/1", "epoch": 1, "meta": {}, "settings": {}}))
    os.mkfifo(out / "resume.safetensors")
    from cernet_cli.training.resume import ResumeError, load_state

    with pytest.raises(ResumeError, match="not a regular file"):
        load_state(out, {})
    from cernet_cli.inference.calibration import load_calibration
    from cernet_cli.model.memory import load_model

    run = tmp_path / "m"
    shutil.copytree(model, run)
    os.mkfifo(run / "seed_00.recognition.json")
    assert load_calibration(load_model(run)) is None  # not read, not hung
    from cernet_cli.inference.calibration import Calibration, save_calibration

    save_calibration(load_model(run), Calibration(2.0))  # replaced by a file: the write never blocks on it
    assert load_calibration(load_model(run)).temperature == 2.0
    refused(
        cli(
            "data",
            "import",
            tmp_path / "nowhere",
            "--format",
            "lerobot",
            "--urdf",
            fifo,
            "--tip-frame",
            "t",
            "--out",
            tmp_path / "x.npz",
        ),
        "not a regular file",
    )


def test_inside_root(tmp_path):
    assert readers.inside(tmp_path, "a/b.parquet", "x") == (tmp_path / "a/b.parquet").resolve()
    for rel in ("../x", "/etc/passwd", "a/../../x"):
        with pytest.raises(readers.ReadError, match="leaves the folder"):
            readers.inside(tmp_path, rel, "x")
    (tmp_path / "link").symlink_to("/etc")
    with pytest.raises(readers.ReadError, match="leaves the folder"):
        readers.inside(tmp_path, "link/passwd", "x")


def test_zip_bomb_sized_from_the_directory(tmp_path, monkeypatch):
    """A small deflated .npz that would inflate past the limit is refused before inflating."""
    path = tmp_path / "bomb.npz"
    np.savez_compressed(
        path,
        trajectories=np.zeros((64, 2**15, 3), np.float32),
        labels=np.array(["a"] * 64),
        dt=np.float64(0.05),
        metadata=np.array("{}"),
    )
    assert path.stat().st_size < 2**20
    monkeypatch.setattr(readers, "MAX_ARCHIVE_BYTES", 2**20)
    refused(cli("data", "info", path), "would inflate to")


# --- regressions of issue 27, one per case ---------------------------------------------------------
def test_lerobot_data_path_outside_the_folder(lerobot, tmp_path):
    """Item 7: an absolute or ../ data_path is refused, nothing outside the dataset read."""
    for dp in ("/etc/{chunk_index}{file_index}", "../../x/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"):
        root = tmp_path / "lr"
        shutil.rmtree(root, ignore_errors=True)
        shutil.copytree(lerobot, root)
        _edit(root, data_path=dp)
        refused(cli("data", "import", root, "--out", tmp_path / "x.npz"), "leaves the folder")


def _edit(root, **changes):
    info = json.loads((root / "meta/info.json").read_text())
    info.update(changes)
    (root / "meta/info.json").write_text(json.dumps(info))


INFO_CASES = {
    "missing data_path": ({"data_path": None}, "data_path must be text"),
    "int data_path": ({"data_path": 5}, "data_path must be text"),
    "{bogus} data_path": ({"data_path": "data/{bogus}.parquet"}, "names 'bogus'"),
    "attribute in data_path": ({"data_path": "{chunk_index.real}"}, "names 'chunk_index.real'"),
    "int feature": ({"features": {"observation.ee_pos": 3}}, "not an object"),
    "string fps": ({"fps": "20"}, "fps must be a number"),
}


@pytest.mark.parametrize("case", list(INFO_CASES))
def test_lerobot_info_cases(lerobot, tmp_path, case):
    """Item 17: info.json values of the wrong type -> one line each."""
    changes, match = INFO_CASES[case]
    root = tmp_path / "lr"
    shutil.copytree(lerobot, root)
    info = json.loads((root / "meta/info.json").read_text())
    for k, v in changes.items():
        if v is None:
            info.pop(k)
            info["codebase_version"] = "v2.1"
        else:
            info[k] = v
    (root / "meta/info.json").write_text(json.dumps(info))
    if case == "missing data_path":
        match = "missing 'data_path'"
    refused(cli("data", "import", root, "--out", tmp_path / "x.npz"), match)


def test_lerobot_v30_default_data_path(lerobot, tmp_path):
    """A v3.0 info.json without data_path uses LeRobot's default template (was a KeyError, round 3)."""
    root = tmp_path / "lr"
    shutil.copytree(lerobot, root)
    info = json.loads((root / "meta/info.json").read_text())
    info.pop("data_path")
    (root / "meta/info.json").write_text(json.dumps(info))
    assert import_lerobot(root).labels == ["a", "b", "c"]


def test_lerobot_huge_fps_literal(lerobot, tmp_path):
    root = tmp_path / "lr"
    shutil.copytree(lerobot, root)
    text = (root / "meta/info.json").read_text()
    (root / "meta/info.json").write_text(text.replace('"fps": 20', '"fps": 1' + "0" * 400))
    refused(cli("data", "import", root, "--out", tmp_path / "x.npz"), "larger than")


V21_CASES = {
    "null length": (lambda e: e.update(length=None), "length must be a whole number"),
    "no episode_index": (lambda e: e.pop("episode_index"), "missing 'episode_index'"),
    "duplicate episode_index": (lambda e: e.update(episode_index=0), "appears twice"),
}


@pytest.mark.parametrize("case", list(V21_CASES))
def test_lerobot_v21_episode_cases(lerobot, tmp_path, case):
    """Items 11, 17: null length, missing index, every episode index 0 (gave 3 copies of one letter)."""
    root = _v21(lerobot, tmp_path / "v21")
    fn, match = V21_CASES[case]
    eps = [json.loads(line) for line in (root / "meta/episodes.jsonl").read_text().splitlines()]
    for e in eps[1:]:
        fn(e)
    (root / "meta/episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    with pytest.raises(LeRobotError, match=match):
        import_lerobot(root)


def test_lerobot_v21_other_cases(lerobot, tmp_path):
    root = _v21(lerobot, tmp_path / "v21")
    assert import_lerobot(root).labels == ["a", "b", "c"]  # the converted folder itself imports
    (root / "meta/episodes.jsonl").write_text("[1, 2]\n")
    refused(cli("data", "import", root, "--out", tmp_path / "x.npz"), "not a JSON object")
    root = _v21(lerobot, tmp_path / "v21")
    (root / "meta/tasks.jsonl").write_text('{"task_index": 0, "task": null}\n')
    refused(cli("data", "import", root, "--out", tmp_path / "x.npz"), "non-empty text")
    root = _v21(lerobot, tmp_path / "v21")
    _edit(root, chunks_size=0)
    refused(cli("data", "import", root, "--out", tmp_path / "x.npz"), "chunks_size must be in 1..")


def test_lerobot_v30_null_task_and_chunk(lerobot, tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path / "lr"
    shutil.copytree(lerobot, root)
    p = root / "meta/tasks.parquet"
    t = pq.read_table(p)
    pq.write_table(t.set_column(t.column_names.index("task"), "task", pa.array([None] * t.num_rows, pa.string())), p)
    refused(cli("data", "import", root, "--out", tmp_path / "x.npz"), "non-empty text")
    shutil.rmtree(root)
    shutil.copytree(lerobot, root)
    p = root / "meta/episodes/chunk-000/file-000.parquet"
    t = pq.read_table(p)
    i = t.column_names.index("data/chunk_index")
    pq.write_table(t.set_column(i, "data/chunk_index", pa.array([None] * t.num_rows, pa.int64())), p)
    refused(cli("data", "import", root, "--out", tmp_path / "x.npz"), "data/chunk_index must be a whole number")


def _joint_map(tmp_path, **edits) -> Path:
    """small_arm.toml with ``key = literal`` lines replaced (the URDF path made absolute)."""
    src = ROOT / "backends/dynamixel/configs/small_arm.toml"
    out = []
    for line in src.read_text().splitlines():
        k = line.split("=")[0].strip()
        if k in edits:
            line = f"{k} = {edits[k]}"
        elif k == "urdf":
            rel = line.split("=")[1].split("#")[0].strip().strip('"')
            line = f"urdf = {json.dumps(str(src.parent / rel))}"
        out.append(line)
    p = tmp_path / "arm.toml"
    p.write_text("\n".join(out) + "\n")
    return p


JOINT_CASES = {
    "limits inf": ({"limits_deg": "[-inf, inf]"}, "limits_deg[1]: holds inf"),
    "zero offset inf": ({"zero_offset_deg": "inf"}, "zero_offset_deg: holds inf"),
    "string limits": ({"limits_deg": '["a", "b"]'}, "limits_deg must be"),
    "string home": ({"home_deg": '"up"'}, "home_deg must be a number"),
    "home 1e9": ({"home_deg": "1e9"}, "home_deg must be in"),
    "protocol list": ({"protocol": "[2]"}, "protocol must be a number"),
    "baudrate list": ({"baudrate": "[1]"}, "baudrate must be a whole number"),
    "max_step list": ({"max_step": "[0.01]"}, "max_step must be a number"),
    "max_step 0": ({"max_step": "0.0"}, "max_step"),
    "urdf int": ({"urdf": "5"}, "urdf must be text"),
    "deep": ({"tip_frame": "[" * 200 + "]" * 200}, "nested more than"),
}


@pytest.mark.parametrize("case", list(JOINT_CASES))
def test_joint_map_cases(tmp_path, case):
    """Item 18 (and 11: max_step = 0 no longer becomes 0.03; home_deg=1e9 no longer loops): one line each,
    through the CLI on the emulated arm."""
    edits, match = JOINT_CASES[case]
    path = _joint_map(tmp_path, **edits)
    r = cli(
        "record",
        "--backend",
        "dynamixel",
        "-o",
        f"config={path}",
        "-o",
        "emulate=true",
        "--letters",
        "a",
        "--countdown",
        0,
        "--out",
        tmp_path / "r.npz",
    )
    refused(r, match)


RESUME_CASES = {
    "list": ("[1, 2]", "not a JSON object"),
    "meta list": ({"meta": [1]}, "meta must be a table/object"),
    "null adam_step": ({"meta": {"adam_step": None}}, "adam_step must be a number"),
    "no epoch": ({"epoch": None}, "missing 'epoch'"),
    "list settings": ({"settings": [1]}, "settings must be a table/object"),
}


@pytest.mark.parametrize("case", list(RESUME_CASES))
def test_tampered_resume_json(tmp_path, case):
    """Item 18: a tampered resume.json -> one line, no traceback."""
    change, match = RESUME_CASES[case]
    out = tmp_path / "run"
    out.mkdir()
    doc = {"format": "cernet-resume/1", "epoch": 3, "meta": {"adam_step": 3.0}, "settings": {}}
    if isinstance(change, str):
        text = change
    else:
        for k, v in change.items():
            if v is None and k == "epoch":
                doc.pop(k)
            else:
                doc[k] = v
        text = json.dumps(doc)
    (out / "resume.json").write_text(text)
    refused(cli("train", "--data", "builtin", "--preset", "A", "--epochs", 5, "--resume", "--out", out), match)


def _tamper(model, tmp_path, fn) -> Path:
    run = tmp_path / "m"
    shutil.copytree(model, run)
    cfg = json.loads((run / "seed_00.json").read_text())
    fn(cfg)
    (run / "seed_00.json").write_text(json.dumps(cfg, allow_nan=True))
    return run


def test_checkpoint_refusals(model, tmp_path):
    """Item 10: NaN weights, a scaler of +-1e308, duplicate class names, int64 weights: refused by every
    command that loads the model (infer as generate and perturb)."""
    from safetensors.torch import load_file, save_file

    run = _tamper(model, tmp_path, lambda c: c["scaler"].update(lo=-1e308, hi=1e308))
    refused(cli("infer", "--model", run, "--letter-trials", 1), "not a robot's workspace")
    shutil.rmtree(run)
    run = _tamper(model, tmp_path, lambda c: c.update(classes=["a", "a", "c"]))
    refused(cli("infer", "--model", run, "--letter-trials", 1), "class names must be unique")
    for bad in (-1, 0, 3.5):  # was a RuntimeError from torch.empty (round 3)
        shutil.rmtree(run)
        run = _tamper(model, tmp_path, lambda c: c["model"].update(n_classes=bad))
        refused(cli("infer", "--model", run, "--letter-trials", 1), "model.n_classes must be a whole number")
    for change, match in [
        (lambda t: t.clone().fill_(float("nan")), "NaN or infinity"),
        (lambda t: t.long(), "not floating point"),
    ]:
        shutil.rmtree(run)
        run = _tamper(model, tmp_path, lambda c: None)
        w = load_file(str(run / "seed_00.safetensors"))
        k = sorted(w)[0]
        w[k] = change(w[k])
        save_file(w, str(run / "seed_00.safetensors"))
        refused(cli("infer", "--model", run, "--letter-trials", 1), match)


def test_calibration_temperature_refused():
    from cernet_cli.inference.calibration import Calibration

    for t in (float("nan"), -1.0, 0.0, float("inf")):
        with pytest.raises(ValueError, match="temperature"):
            Calibration(t)
    assert Calibration.from_json({"format": Calibration(1.0).to_json()["format"], "temperature": 2.0}).temperature == 2.0


def test_json_output_has_no_nan_tokens(tmp_path):
    from cernet_cli.cli.common import write_json

    p = tmp_path / "s.json"
    write_json(p, {"a": float("nan"), "b": [np.float64("inf"), 1.5], "c": np.array([np.nan, 2.0])})
    text = p.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": [None, 2.0]}


def test_long_datasets_refused():
    """Item 12: train accepted 200k-step data that load_model then refused; now the dataset is refused."""
    with pytest.raises(DatasetError, match="at most 100,000"):
        Dataset(np.zeros((1, 200_000, 3), np.float32), ["a"])


def test_option_ranges(model, tmp_path):
    """Items 12, 15: generate --steps 1, perturb --start 500 --end 600, record --countdown inf/nan,
    a 300-char --json name: refused before anything moves."""
    for args in (
        ["generate", "--model", model, "--steps", 1, "--out", tmp_path / "g"],
        ["record", "--countdown", "inf", "--letters", "a", "--out", tmp_path / "r.npz"],
        ["record", "--countdown", "nan", "--letters", "a", "--out", tmp_path / "r.npz"],
    ):
        r = cli(*args)
        assert r.exit_code == 2 and "Traceback" not in r.output and not (tmp_path / "g").exists(), r.output
    refused(
        cli("perturb", "--model", model, "--start", 500, "--end", 600, "--out", tmp_path / "p"), "must end before the last step"
    )
    r = cli("data", "info", "builtin", "--json", tmp_path / ("j" * 300 + ".json"))
    assert r.exit_code == 2 and "is 305 bytes" in " ".join(r.output.split()) and "Traceback" not in r.output, r.output
    refused(cli("generate", "--model", model, "--out", tmp_path / ("j" * 300)), "more than this file system allows")


def test_demo_rerun_spec_checked_first(tmp_path, monkeypatch):
    """Item 12: demo --rerun bogus wrote ./bogus and a report naming demo.rrd; now refused before training."""
    monkeypatch.chdir(tmp_path)
    refused(cli("demo", "--rerun", "bogus", "--out", tmp_path / "d"), "use one of")
    assert not (tmp_path / "bogus").exists() and not (tmp_path / "d").exists()


def test_markup_and_long_labels(tmp_path):
    """Items 14, 16: labels and paths with rich markup print as text; a 100k-character label prints
    (highlighting was quadratic); the files are written and the command exits 0."""
    ds = toy_dataset(3, 30)
    weird = tmp_path / "we[/]ird"  # "we[" / "]ird"
    weird.mkdir(parents=True)
    src = weird / "mk.npz"
    save_dataset(Dataset(ds.trajectories, ["[/]", "[bold]x", "c" * 100_000], 0.05, {"source": "[/]"}), src)
    r = cli("data", "info", src)
    assert r.exit_code == 0 and "[/]" in r.output and "[bold]x" in r.output, r.output
    r = cli("data", "import", src, "--out", weird / "x[/b].npz")
    assert r.exit_code == 0, r.output
    assert load_dataset(weird / "x[/b].npz").labels[:2] == ["[/]", "[bold]x"]


def test_infer_from_overlong_trials(model, tmp_path):
    """Item 16: --from with trials far longer than the model's letters is refused, not run for hours."""
    path = tmp_path / "long.npz"
    t = np.linspace(0, 1, 3000)
    save_dataset(Dataset(np.stack([np.stack([0.3 + 0.01 * t, 0.1 + 0 * t, -0.4 + 0 * t], -1)]), ["a"], 0.05), path)
    refused(cli("infer", "--model", model, "--from", path, "--person-draws", "builtin"), "at most 10 x")
