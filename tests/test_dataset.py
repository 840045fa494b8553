"""The dataset format: round trip, the paper's raw .npy, and one clear error per bad file."""

import json
import zipfile

import numpy as np
import pytest

from cernet_cli.constants import LETTERS
from cernet_cli.data.dataset import Dataset, DatasetError, import_raw_npy, load_dataset, save_dataset


def _traj(k=3, t=20, seed=0):
    rng = np.random.default_rng(seed)
    return (np.array([0.3, 0.18, -0.4]) + 0.05 * rng.standard_normal((k, t, 3))).astype(np.float32)


def test_round_trip(tmp_path):
    ds = Dataset(_traj(4), ["a", "b", "a", "c"], 0.05, {"robot": "reachy2021", "source": "test"})
    path = save_dataset(ds, tmp_path / "d")  # the suffix is added
    assert path.name == "d.npz"
    back = load_dataset(path)
    assert np.array_equal(back.trajectories, ds.trajectories)
    assert back.trajectories.dtype == np.float32
    assert back.labels == ["a", "b", "a", "c"] and back.classes == ["a", "b", "c"]
    assert back.dt == 0.05
    assert back.metadata["robot"] == "reachy2021" and back.metadata["frame"] == "torso"
    # readable with no pickle at all, and holds exactly the documented arrays
    with np.load(path, allow_pickle=False) as z:
        assert sorted(z.files) == ["dt", "labels", "metadata", "trajectories"]
        assert json.loads(str(z["metadata"]))["source"] == "test"
    assert [l for l in back.first_per_class().labels] == ["a", "b", "c"]


def _npz(tmp_path, name="bad.npz", **arrays):
    p = tmp_path / name
    np.savez(p, **arrays)
    return p


def _error(path) -> str:
    with pytest.raises(DatasetError) as e:
        load_dataset(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg  # one line that names the file
    return msg


def test_bad_files_each_give_one_clear_error(tmp_path):
    good = _traj(2, 10)
    labels = np.array(["a", "b"])
    assert "shape (K, T, 3)" in _error(_npz(tmp_path, "shape.npz", trajectories=good[..., :2], labels=labels))
    nan = good.copy()
    nan[1, 4, 2] = np.nan
    assert "NaN" in _error(_npz(tmp_path, "nan.npz", trajectories=nan, labels=labels))
    assert "numbers" in _error(_npz(tmp_path, "str.npz", trajectories=np.full((2, 10, 3), "x"), labels=labels))
    assert "missing labels" in _error(_npz(tmp_path, "nolab.npz", trajectories=good))
    assert "2 labels for 3 trajectories" in _error(_npz(tmp_path, "count.npz", trajectories=_traj(3, 10), labels=labels))
    assert "pickled" in _error(_npz(tmp_path, "obj.npz", trajectories=np.array([good[0], "x"], dtype=object), labels=labels))
    assert "metres" in _error(_npz(tmp_path, "mm.npz", trajectories=good * 1000, labels=labels))
    assert "not a readable .npz" in _error(_truncated(tmp_path, good))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a dataset at all")
    assert "neither" in _error(junk)
    assert "is a folder" in _error(tmp_path)
    assert "no such file" in _error(tmp_path / "absent.npz")


def _truncated(tmp_path, good):
    p = save_dataset(Dataset(good, ["a", "b"]), tmp_path / "full.npz")
    data = p.read_bytes()
    bad = tmp_path / "truncated.npz"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(zipfile.BadZipFile):  # really broken, not just renamed
        zipfile.ZipFile(bad)
    return bad


def test_raw_npy_errors(tmp_path):
    p = tmp_path / "str.npy"
    np.save(p, np.full((2, 10, 3), "x"))
    assert "numbers" in _error(p)
    p = tmp_path / "many.npy"
    np.save(p, _traj(27, 5))
    assert "no labels" in _error(p)
    p = tmp_path / "obj.npy"
    np.save(p, np.array([1, None], dtype=object))
    assert "pickled" in _error(p)


def test_truncated_npy_is_a_dataset_error(tmp_path):
    p = tmp_path / "t.npy"
    np.save(p, _traj(26, 100))
    p.write_bytes(p.read_bytes()[:5000])
    _error(p)


def test_truncated_npy_message_says_truncated(tmp_path):
    p = tmp_path / "t.npy"
    np.save(p, _traj(26, 100))
    p.write_bytes(p.read_bytes()[:5000])
    assert "pickled" not in _error(p)


def test_import_paper_npy(shared, tmp_path):
    src = shared / "data" / "reachy_alphabet_26x100x3.npy"
    ds = import_raw_npy(src)
    assert ds.trajectories.shape == (26, 100, 3) and ds.trajectories.dtype == np.float32
    assert ds.labels == list(LETTERS)
    raw = np.load(src, allow_pickle=False)
    assert np.allclose(ds.trajectories, raw, atol=1e-6)
    # the facts of the paper data the built-in alphabet copies (constants.TABLE_Z: table near -0.40, letters in this box)
    assert abs(np.percentile(raw[..., 2], 5) + 0.40) < 0.01
    assert 0.17 < raw[..., 0].min() and raw[..., 0].max() < 0.44
    assert 0.05 < raw[..., 1].min() and raw[..., 1].max() < 0.29
    back = load_dataset(save_dataset(ds, tmp_path / "reachy.npz"))
    assert np.array_equal(back.trajectories, ds.trajectories) and back.labels == ds.labels


# --- PbDlib 2Dletters -----------------------------------------------------------------------------


def _pbdlib_folder(tmp_path, letters="AB", n=3, length=200):
    import scipy.io

    rng = np.random.default_rng(1)
    for j, c in enumerate(letters):
        demos = np.empty((1, n + j), dtype=object)
        for i in range(n + j):
            t = np.linspace(0, 2 * np.pi, length)
            pos = np.stack([6 * np.cos(t) + i, 8 * np.sin(t)]) + 0.1 * rng.standard_normal((2, length))
            demos[0, i] = {"pos": pos, "vel": np.zeros((2, length))}
        scipy.io.savemat(tmp_path / f"{c}.mat", {"demos": demos})
    return tmp_path


def test_pbdlib_synthetic(tmp_path):
    from cernet_cli.constants import TABLE_Z
    from cernet_cli.data.pbdlib import SCALE, import_pbdlib

    ds = import_pbdlib(_pbdlib_folder(tmp_path), steps=60)
    assert ds.trajectories.shape == (3 + 4, 60, 3)
    assert ds.labels == ["a"] * 3 + ["b"] * 4
    assert ds.first_per_class().labels == ["a", "b"]
    z = ds.trajectories[..., 2]
    assert np.all(z[:, 0] > TABLE_Z + 0.05) and np.all(z[:, -1] > TABLE_Z + 0.05)
    flat = import_pbdlib(tmp_path, steps=60, lifts=False)
    assert np.allclose(flat.trajectories[..., 2], TABLE_Z)
    # placement: page up (pbdlib +v) is torso +x, page right (+u) is torso -y, SCALE m per unit
    a = flat.trajectories[0].astype(np.float64)
    assert np.isclose(np.ptp(a[:, 0]), 16 * SCALE, rtol=0.05) and np.isclose(np.ptp(a[:, 1]), 12 * SCALE, rtol=0.05)
    assert a[0, 1] < 0.185 and a[15, 0] > a[0, 0] and a[15, 1] > a[0, 1]  # starts right, goes up and left
    assert import_pbdlib(tmp_path, letters="b").labels == ["b"] * 4


def test_pbdlib_bad_folders(tmp_path):
    from cernet_cli.data.pbdlib import import_pbdlib

    with pytest.raises(DatasetError, match="no such folder"):
        import_pbdlib(tmp_path / "absent")
    f = tmp_path / "file.mat"
    f.write_bytes(b"x")
    with pytest.raises(DatasetError, match="is a file"):
        import_pbdlib(f)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match="no PbDlib letter files"):
        import_pbdlib(empty)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "A.mat").write_bytes(b"MATLAB garbage" * 20)
    with pytest.raises(DatasetError, match="not a readable MATLAB file"):
        import_pbdlib(junk)
    other = tmp_path / "other"
    other.mkdir()
    import scipy.io

    scipy.io.savemat(other / "A.mat", {"something": np.zeros(3)})
    with pytest.raises(DatasetError, match="no 'demos'"):
        import_pbdlib(other)
    ok = tmp_path / "ok"
    ok.mkdir()
    _pbdlib_folder(ok, "A")
    with pytest.raises(DatasetError, match="no B.mat"):
        import_pbdlib(ok, letters="ab")
    with pytest.raises(DatasetError, match="a-z"):
        import_pbdlib(ok, letters="a1")


def test_pbdlib_real(shared):
    import scipy.io

    from cernet_cli.constants import TABLE_Z
    from cernet_cli.data.pbdlib import import_pbdlib

    folder = shared / "data" / "pbdlib_2Dletters"
    ds = import_pbdlib(folder, letters="abz")
    n = {c: scipy.io.loadmat(folder / f"{c.upper()}.mat")["demos"].shape[1] for c in "abz"}
    assert ds.trajectories.shape == (sum(n.values()), 100, 3)
    assert ds.labels == ["a"] * n["a"] + ["b"] * n["b"] + ["z"] * n["z"]
    first = ds.first_per_class()
    assert first.labels == ["a", "b", "z"]
    assert np.array_equal(first.trajectories[1], ds.trajectories[n["a"]])  # file order kept
    a = ds.trajectories
    assert 0.18 <= a[..., 0].min() and a[..., 0].max() <= 0.43
    assert 0.06 <= a[..., 1].min() and a[..., 1].max() <= 0.28
    assert np.isclose(a[..., 2].min(), TABLE_Z, atol=1e-6)
    assert ds.metadata["robot"] == "reachy2021" and ds.metadata["frame"] == "torso"
