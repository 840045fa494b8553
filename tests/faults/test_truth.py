"""No silent wrong ground truth (issue 13, item 5): a model remembers its training data by path and
content hash; gone or changed is an error that says so, never a quiet switch to the built-in letters."""

import json
import shutil

import numpy as np
import pytest
from conftest import invoke, one_line_error

from cernet_cli.data.dataset import Dataset, DatasetError, content_hash, load_dataset, save_dataset
from cernet_cli.data.truth import truth_for
from cernet_cli.model.memory import load_model

pytestmark = pytest.mark.faults


def test_model_stores_path_and_hash(model_dir, data_file):
    # before: only metadata["source"] ("cernet record --backend sim"), not a path
    d = load_model(model_dir).meta["data"]
    assert d["path"] == str(data_file.resolve()) and d["sha256"] == content_hash(load_dataset(data_file))
    assert not d["builtin"]


def test_truth_is_the_training_data(model_dir, data_file):
    ref = truth_for(load_model(model_dir))
    np.testing.assert_array_equal(ref.trajectories, load_dataset(data_file).first_per_class().trajectories)


def _moved(model_dir, data_file, tmp_path, change):
    """A copy of the model and of its data, the data then changed by ``change(path)``."""
    m, d = tmp_path / "m", tmp_path / "abc.npz"
    shutil.copytree(model_dir, m)
    shutil.copy(data_file, d)
    cfg = m / "seed_00.json"
    meta = json.loads(cfg.read_text())
    meta["data"]["path"] = str(d)
    cfg.write_text(json.dumps(meta))
    change(d)
    return m


def test_changed_training_data_is_refused(model_dir, data_file, tmp_path):
    def change(p):
        ds = load_dataset(p)
        save_dataset(Dataset(ds.trajectories + 0.01, ds.labels, ds.dt, ds.metadata), p)

    m = _moved(model_dir, data_file, tmp_path, change)
    with pytest.raises(DatasetError, match="has changed since"):
        truth_for(load_model(m))
    line = one_line_error(invoke("generate", "--model", m, "--letters", "a", "--out", tmp_path / "G"))
    assert "--truth" in line


def test_missing_training_data_is_refused_not_replaced_by_builtin(model_dir, data_file, tmp_path):
    # before: truth_for found no file and silently used the built-in alphabet
    m = _moved(model_dir, data_file, tmp_path, lambda p: p.unlink())
    with pytest.raises(DatasetError, match="not on disk"):
        truth_for(load_model(m))
    line = one_line_error(invoke("generate", "--model", m, "--letters", "a", "--out", tmp_path / "G"))
    assert "--truth" in line
    assert truth_for(load_model(m), "builtin").classes[:3] == list("abc")  # --truth still works


def test_source_text_is_not_a_truth_path(model_dir, tmp_path):
    """An older model that stored only a source text (no path): an error, not the built-in letters."""
    m = tmp_path / "m"
    shutil.copytree(model_dir, m)
    cfg = m / "seed_00.json"
    meta = json.loads(cfg.read_text())
    meta["data"] = {"source": "cernet record --backend sim", "n": 3}
    cfg.write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="no content hash"):
        truth_for(load_model(m))


def test_builtin_model_uses_builtin(tmp_path):
    from cernet_cli.training.parts import data_identity

    d = data_identity("builtin", load_dataset("builtin"))
    assert d["builtin"] and d["path"] is None

    class M:
        meta = {"data": d}
        classes = list("abc")

    assert truth_for(M()).classes[:3] == list("abc")
