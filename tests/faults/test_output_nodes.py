"""Nothing a user owns is replaced (issue 42, items 1-2): every command's ``--out`` and ``--json``
pointed at a character device, a FIFO, a symlink to a device or a folder is refused with one line
before any work, and the node is left as it was."""

import os
import stat

import pytest
from conftest import invoke, one_line_error

pytestmark = [pytest.mark.faults, pytest.mark.timeout(120)]

NULL = os.makedev(1, 3)  # the numbers of /dev/null: writing to it is harmless


def _make(kind: str, path):
    if kind == "chardev":
        try:
            os.mknod(path, stat.S_IFCHR | 0o666, NULL)
        except (PermissionError, OSError) as e:
            pytest.skip(f"cannot make a device node here ({e})")
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "devlink":
        os.symlink("/dev/null", path)
    else:
        path.mkdir()
    return path


def _untouched(kind: str, path) -> bool:
    st = os.lstat(path)
    if kind == "chardev":
        return stat.S_ISCHR(st.st_mode) and st.st_rdev == NULL
    if kind == "fifo":
        return stat.S_ISFIFO(st.st_mode)
    if kind == "devlink":
        return stat.S_ISLNK(st.st_mode) and os.readlink(path) == "/dev/null" and stat.S_ISCHR(os.stat("/dev/null").st_mode)
    return stat.S_ISDIR(st.st_mode) and not any(path.iterdir())


# Every command that writes: its arguments, with OUT (a folder or file it writes) and JSON (--json)
# filled in.  Tiny settings: each must refuse before its work, so none of them runs.
def _commands(model_dir, data_file):
    m, d = str(model_dir), str(data_file)
    return {
        "train": ["train", "--data", d, "--preset", "A", "--epochs", 2, "--threads", 1, "--device", "cpu", "--out", "OUT"],
        "record": ["record", "--backend", "sim", "--letters", "a", "--steps", 10, "--out", "OUT"],
        "generate": ["generate", "--model", m, "--letters", "a", "--out", "OUT"],
        "perturb": ["perturb", "--model", m, "--letters", "a", "--out", "OUT"],
        "infer": ["infer", "--model", m, "--letter-trials", 1, "--out", "OUT"],
        "evaluate": ["evaluate", "--runs", m, "--data", d, "--backend", "sim", "--no-dmp", "--out", "OUT"],
        "data export": ["data", "export", d, "--out", "OUT"],
        "data import": ["data", "import", d, "--out", "OUT"],
        "data show": ["data", "show", d, "--out", "OUT"],
        "sweep": ["sweep", "--preset", "A", "--epochs", 1, "--engine", "local", "--data", d, "--out", "OUT"],
    }


FILE_OUT = {"data import", "data show"}  # --out names a file (data import: or a folder to write into)
NO_JSON = {"data show"}
KINDS = ["chardev", "fifo", "devlink", "folder"]
NAMES = list(_commands("M", "D"))


def _refused(r) -> str:
    """Exit 2 and one message, no traceback: one ``error:`` line, or typer's usage error for an
    option refused while the options are parsed (``--json``).  The message, its spaces removed."""
    assert r.exit_code == 2, (r.exit_code, r.output, r.exception)
    assert not isinstance(r.exception, Exception) or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output
    if "Invalid value for" in r.stderr:
        return "".join(r.stderr.replace("│", "").split())
    return "".join(one_line_error(r).split())


def _args(template, out, json_path):
    args = [out if a == "OUT" else a for a in template]
    return args + (["--json", json_path] if json_path is not None else [])


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", NAMES)
def test_out_at_a_node_is_refused_untouched(model_dir, data_file, tmp_path, name, kind):
    # before: `data import --out /dev/full` wrote /dev/full.npz; `data show --out FIFO` hung
    if kind == "folder" and (name not in FILE_OUT or name == "data import"):
        pytest.skip("a folder is what this --out takes")
    node = _make(kind, tmp_path / "null")
    summary = tmp_path / "summary.json"
    r = invoke(*_args(_commands(model_dir, data_file)[name], node, None if name in NO_JSON else summary))
    assert "null" in _refused(r)
    assert _untouched(kind, node)
    assert not summary.exists()  # refused before the work


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("name", [n for n in NAMES if n not in NO_JSON])
def test_json_at_a_node_is_refused_untouched(model_dir, data_file, tmp_path, name, kind):
    # before: `data export builtin --out DIR --json DEV` replaced the device node with a JSON file
    node = _make(kind, tmp_path / "null")
    out = tmp_path / ("out.npz" if name in FILE_OUT else "out")
    r = invoke(*_args(_commands(model_dir, data_file)[name], out, node))
    assert "null" in _refused(r)
    assert _untouched(kind, node)
    assert not out.exists()  # refused before the work


@pytest.mark.parametrize("name", [n for n in NAMES if n not in NO_JSON])
def test_json_where_no_file_can_be_made_is_refused_first(model_dir, data_file, tmp_path, name):
    # before: `generate --json /proc/version` ran the whole generation, then failed to write it
    out = tmp_path / ("out.npz" if name in FILE_OUT else "out")
    r = invoke(*_args(_commands(model_dir, data_file)[name], out, "/proc/version"))
    assert "/proc/version" in _refused(r)
    assert not out.exists()


@pytest.mark.parametrize("name", NAMES)
def test_out_where_no_file_can_be_made_is_refused_first(model_dir, data_file, tmp_path, name):
    summary = tmp_path / "summary.json"
    out = "/proc/cernet_out.npz" if name in FILE_OUT else "/proc/cernet_out"
    r = invoke(*_args(_commands(model_dir, data_file)[name], out, None if name in NO_JSON else summary))
    assert "/proc" in _refused(r) and not summary.exists()


@pytest.mark.parametrize("kind", KINDS)
def test_no_json_write_replaces_a_node(tmp_path, kind):
    # the last guard under every command's --json: write_json never renames a file over a node
    from cernet_cli.files import FileError, write_json

    node = _make(kind, tmp_path / "null")
    with pytest.raises(FileError, match="null"):
        write_json(node, {"a": 1})
    assert _untouched(kind, node)
