"""`cernet data import` of the $1 unistroke gesture logs (cernet_cli/data/dollar.py): time
resampling, placement, labels, per-take records, selections, and hostile files."""

import datetime as dt
import json
import os
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from cernet_cli.cli import app
from cernet_cli.constants import TABLE_Z
from cernet_cli.data import dollar
from cernet_cli.data.dataset import Dataset, DatasetError, load_dataset, save_dataset

runner = CliRunner()

HEAD = '\ufeff<?xml version="1.0" encoding="utf-8" standalone="yes"?>\r\n'
STROKE = [(10, 20, 1000), (60, 20, 1016), (110, 20, 1040), (110, 70, 1100), (110, 120, 1190)]


def take_xml(name="arrow01", subject="5", speed="medium", number="1", points=STROKE, numpts=None, extra=""):
    rows = "".join(f'  <Point X="{x}" Y="{y}" T="{t}" />\r\n' for x, y, t in points)
    n = len(points) if numpts is None else numpts
    return (
        f'{HEAD}<Gesture Name="{name}" Subject="{subject}" Speed="{speed}" Number="{number}" NumPts="{n}" '
        f'Millseconds="190" AppName="Gestures" AppVer="3.7.0.0" Date="Friday, March 09, 2007" '
        f'TimeOfDay="9:53:43 PM"{extra}>\r\n{rows}</Gesture>'
    )


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(text.encode("utf-8") if isinstance(text, str) else text)
    return path


def logs(root, subjects=("s05", "s07"), speeds=("slow", "medium"), gestures=("arrow", "v"), takes=(1, 2, 3)):
    """A small xml_logs tree: subjects x speeds x gestures x takes, every take the same stroke
    shifted by its take number."""
    for s in subjects:
        for sp in speeds:
            for g in gestures:
                for k in takes:
                    pts = [(x + k, y, t + 10_000 * k) for x, y, t in STROKE]
                    write(root / s / sp / f"{g}{k:02d}.xml", take_xml(f"{g}{k:02d}", s[1:], sp, str(k), pts))
    return root


def test_a_take_is_resampled_in_time_from_its_stamps(tmp_path):
    """Points 1-3 (x 10 -> 110) take 40 of the 190 ms: evenly in time, x reaches 110 after ~21 %
    of the samples (evenly by point index it would take 40 %)."""
    path = write(tmp_path / "s05" / "medium" / "arrow01.xml", take_xml())
    xy, label, rec = dollar.read_take(path, "s05/medium/arrow01.xml")
    assert label == "arrow" and xy.shape == (dollar.SAMPLES, 2)
    t = np.linspace(0, 190, dollar.SAMPLES)
    np.testing.assert_allclose(xy[:, 0], np.interp(t, [0, 16, 40, 100, 190], [10, 60, 110, 110, 110]))
    first_at_110 = int(np.argmax(xy[:, 0] >= 110 - 1e-9))
    assert first_at_110 == int(np.ceil(40 / 190 * (dollar.SAMPLES - 1)))
    assert rec == {
        "subject": "s05",
        "speed": "medium",
        "take": 1,
        "recorded_at": "2007-03-09T21:53:43",
        "duration_s": 0.19,
        "points": 5,
        "file": "s05/medium/arrow01.xml",
    }


def test_takes_are_placed_like_the_pbdlib_letters(tmp_path):
    """Centred on the table like PbDlib (pbdlib.place), upright (screen y down = page down =
    torso -x), at PIXEL_M m per pixel: the 100 px stroke right is 10 cm towards -y, the 100 px
    stroke down the screen 10 cm towards -x."""
    from cernet_cli.data import alphabet, pbdlib

    write(tmp_path / "arrow01.xml", take_xml())
    ds = dollar.import_dollar(tmp_path)
    assert ds.labels == ["arrow"] and ds.trajectories.shape == (1, 100, 3)
    a = ds.trajectories[0].astype(np.float64)
    down = np.abs(a[:, 2] - TABLE_Z) < 1e-6
    w = a[down]
    assert np.ptp(w[:, 1]) == pytest.approx(0.100, abs=2e-3) and np.ptp(w[:, 0]) == pytest.approx(0.100, abs=2e-3)
    assert w[0, 1] > w[-1, 1] and w[0, 0] > w[-1, 0]  # right is -y, down the screen is -x
    centre = (w.min(0) + w.max(0))[:2] / 2
    np.testing.assert_allclose(centre, alphabet.CENTRE, atol=2e-3)
    xy, _, _ = dollar.read_take(tmp_path / "arrow01.xml", "arrow01.xml")
    c = (xy.min(0) + xy.max(0)) / 2
    uv = np.column_stack([xy[:, 0] - c[0], c[1] - xy[:, 1]])
    np.testing.assert_allclose(a, pbdlib.place(uv, 100, scale=dollar.PIXEL_M), atol=1e-5)


def test_labels_records_and_selections(tmp_path):
    root = logs(tmp_path / "xml_logs")
    ds = dollar.import_dollar(root)
    assert len(ds) == 2 * 2 * 2 * 3 and ds.classes == ["arrow", "v"]
    assert [(r["subject"], r["speed"]) for r in ds.takes[::6]] == [
        ("s05", "slow"),
        ("s05", "medium"),
        ("s07", "slow"),
        ("s07", "medium"),
    ]  # subjects, then speeds in recording order, then gesture and take
    assert [r["take"] for r in ds.takes[:6]] == [1, 2, 3, 1, 2, 3] and ds.labels[:6] == ["arrow"] * 3 + ["v"] * 3
    assert all(dt.datetime.fromisoformat(r["recorded_at"]) == dt.datetime(2007, 3, 9, 21, 53, 43) for r in ds.takes)
    part = dollar.import_dollar(root, subjects="7", speeds="medium", takes="1-2")
    assert [(r["subject"], r["speed"], r["take"]) for r in part.takes] == [("s07", "medium", 1), ("s07", "medium", 2)] * 2
    assert len(dollar.import_dollar(root / "s05")) == 12  # one subject's folder
    one = dollar.import_dollar(root / "s05" / "slow", takes="3")  # one speed's folder
    assert [r["file"] for r in one.takes] == ["arrow03.xml", "v03.xml"]
    with pytest.raises(DatasetError, match="no take with subject s09 .it has s05, s07"):
        dollar.import_dollar(root, subjects="s05,s09")
    with pytest.raises(DatasetError, match="--speed quick: choose from slow, medium, fast"):
        dollar.import_dollar(root, speeds="quick")
    with pytest.raises(DatasetError, match="--takes '3-1'"):
        dollar.import_dollar(root, takes="3-1")
    assert dollar.parse_takes("1-3, 7") == {1, 2, 3, 7}


def test_take_records_round_trip_through_save_and_load(tmp_path):
    """Dataset.takes is written to the .npz and read back; a selection keeps each take's own
    record; a file written without it (every older file) still loads, with takes None."""
    ds = dollar.import_dollar(logs(tmp_path / "logs", subjects=("s05",), speeds=("fast",)))
    back = load_dataset(save_dataset(ds, tmp_path / "d.npz"))
    assert back.takes == ds.takes and back.labels == ds.labels
    assert back.select(["v"]).takes == [r for r, l in zip(ds.takes, ds.labels) if l == "v"]
    assert back.metadata["files_skipped"] == 0
    old = tmp_path / "old.npz"
    np.savez(old, trajectories=ds.trajectories, labels=np.array(ds.labels), dt=np.float64(0.05), metadata=np.array("{}"))
    assert load_dataset(old).takes is None
    assert load_dataset(save_dataset(load_dataset(old), tmp_path / "again.npz")).takes is None


@pytest.mark.parametrize(
    "takes, why",
    [
        ([{"subject": "s05"}], "1 take records for 2 trajectories"),
        ([{"subject": "s05"}, "s07"], "take record 1 must be an object"),
        ([{"subject": "s05"}, {"who": [1, 2]}], "take record 1: 'who' must be a name with"),
    ],
)
def test_take_records_are_checked(tmp_path, takes, why):
    a = np.zeros((2, 10, 3))
    with pytest.raises(DatasetError, match=why):
        Dataset(a, ["a", "b"], takes=takes)
    bad = tmp_path / "bad.npz"
    np.savez(bad, trajectories=a, labels=np.array(["a", "b"]), takes=np.array(json.dumps(takes)))
    with pytest.raises(DatasetError, match=f"bad.npz: {why}"):
        load_dataset(bad)


LAUGHS = (
    '<?xml version="1.0"?>\n<!DOCTYPE lolz [\n <!ENTITY lol "lol">\n'
    + "".join(f' <!ENTITY lol{i} "{("&lol" + (str(i - 1) if i > 1 else "") + ";") * 10}">\n' for i in range(1, 10))
    + ']>\n<Gesture Name="arrow01" Subject="5" Speed="medium" Number="1">&lol9;</Gesture>'
)
GOOD = take_xml()
HOSTILE = {
    "malformed": (GOOD.replace("<Point", "<Point <", 1), "not well-formed XML"),
    "truncated": (GOOD[: len(GOOD) // 2], "malformed or truncated"),
    "empty": ("", "empty file"),
    "bom only": ("\ufeff\r\n", "empty file"),
    "billion laughs": (LAUGHS, "DOCTYPE or an entity"),
    "billion laughs in UTF-16": (LAUGHS.replace('"1.0"?', '"1.0" encoding="utf-16"?').encode("utf-16"), "DOCTYPE or an entity"),
    "NaN point": (take_xml(points=[(10, 20, 0), ("NaN", 20, 10), (30, 20, 20)]), "point 2: X=NaN is not a finite number"),
    "text point": (take_xml(points=[(10, 20, 0), (10, "abc", 10)]), "point 2: Y='abc' is not a number"),
    "no T": (GOOD.replace(' T="1016"', ""), "point 2 has no T"),
    "negative time": (take_xml(points=[(10, 20, -5), (20, 20, 10)]), "negative time T=-5"),
    "time backwards": (take_xml(points=[(10, 20, 0), (20, 20, 30), (30, 20, 20)]), "time does not increase at point 3"),
    "time repeated": (take_xml(points=[(10, 20, 0), (20, 20, 30), (30, 20, 30)]), "time does not increase at point 3"),
    "one point": (take_xml(points=[(10, 20, 0)]), "1 point.s.; a take needs at least 2"),
    "no points": (take_xml(points=[]), "0 point.s.; a take needs at least 2"),
    "NumPts": (take_xml(numpts=9), "holds 5 points but its NumPts says 9"),
    "other root": ('<?xml version="1.0"?><svg><Point X="1" Y="2" T="3"/></svg>', "root element is <'svg'>"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE))
def test_a_broken_file_is_skipped_and_the_rest_imports(tmp_path, case):
    """Chosen policy: the broken file is named and skipped with one line, the rest imports."""
    text, why = HOSTILE[case]
    root = logs(tmp_path / "logs", subjects=("s05",), speeds=("medium",), gestures=("v",), takes=(1, 2))
    write(root / "s05" / "medium" / "arrow01.xml", text)
    ds = dollar.import_dollar(root)
    assert len(ds) == 2 and ds.labels == ["v", "v"]
    assert ds.metadata["files_skipped"] == 1
    (skip,) = ds.metadata["skipped"]
    assert skip["file"] == os.path.join("s05", "medium", "arrow01.xml")
    assert re.search(why, skip["why"]), skip["why"]


def test_the_command_names_each_skipped_file_and_writes_the_rest(tmp_path):
    root = logs(tmp_path / "logs", subjects=("s05",), speeds=("medium",), gestures=("v",), takes=(1, 2))
    write(root / "s05" / "medium" / "arrow01.xml", HOSTILE["billion laughs"][0])
    write(root / "s05" / "medium" / "arrow02.xml", HOSTILE["NaN point"][0])
    out = tmp_path / "d.npz"
    r = runner.invoke(app, ["data", "import", str(root), "--out", str(out)])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    bad = root / "s05" / "medium"
    assert any(line.startswith(f"skipped {bad / 'arrow01.xml'}: declares a DOCTYPE") for line in lines), r.output
    assert any(line.startswith(f"skipped {bad / 'arrow02.xml'}: point 2: X=NaN") for line in lines), r.output
    assert "2 file(s) skipped; the rest imported" in r.output and "Traceback" not in r.output
    ds = load_dataset(out)
    assert len(ds) == 2 and ds.metadata["files_skipped"] == 2 and [t["take"] for t in ds.takes] == [1, 2]


def test_nothing_imports_nothing_is_written(tmp_path):
    root = tmp_path / "logs"
    write(root / "s05" / "fast" / "x01.xml", "")
    write(root / "s05" / "fast" / "x02.xml", HOSTILE["truncated"][0])
    out = tmp_path / "d.npz"
    r = runner.invoke(app, ["data", "import", str(root), "--format", "dollar", "--out", str(out)])
    assert r.exit_code == 2 and not out.exists()
    errors = [line for line in r.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "no take imported, nothing written; 2 file(s) refused" in errors[0], r.output
    assert "x01.xml: empty file" in errors[0]


def test_a_file_over_the_size_cap_is_never_read(tmp_path, monkeypatch):
    """The cap readers.read_bytes applies from the file's size (MAX_XML_BYTES): a 2 GB sparse
    file is refused from its stat, and a real file over a lowered cap the same way."""
    root = logs(tmp_path / "logs", subjects=("s05",), speeds=("slow",), gestures=("v",), takes=(1,))
    huge = root / "s05" / "slow" / "arrow01.xml"
    write(huge, GOOD)
    os.truncate(huge, 2 * 2**30)  # sparse: no disk used
    ds = dollar.import_dollar(root)
    assert ds.labels == ["v"] and "2.15e+03 MB, more than a $1 gesture file may be" in ds.metadata["skipped"][0]["why"]
    huge.unlink()
    write(huge, take_xml(points=[(k, k, 10 * k) for k in range(30)]))
    cap = (root / "s05" / "slow" / "v01.xml").stat().st_size
    monkeypatch.setattr(dollar, "MAX_XML_BYTES", cap)
    (skip,) = dollar.import_dollar(root).metadata["skipped"]
    assert skip["file"].endswith("arrow01.xml") and f"more than a $1 gesture file may be ({cap / 1e6:.3g} MB)" in skip["why"]


def test_a_file_outside_the_selection_is_never_read(tmp_path):
    root = logs(tmp_path / "logs", subjects=("s05",), speeds=("slow", "fast"), gestures=("v",), takes=(1, 2))
    write(root / "s05" / "fast" / "v03.xml", "")
    write(root / "s05" / "slow" / "v03.xml", "")
    assert dollar.import_dollar(root, speeds="slow", takes="1-2").metadata["files_skipped"] == 0
    assert dollar.import_dollar(root, speeds="slow").metadata["files_skipped"] == 1


def test_the_command_selects_and_detects_the_format(tmp_path):
    root = logs(tmp_path / "xml_logs")
    out = tmp_path / "d.npz"
    r = runner.invoke(
        app, ["data", "import", str(root), "--subject", "s05", "--speed", "slow", "--takes", "2-3", "-l", "v", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    ds = load_dataset(out)
    assert ds.labels == ["v", "v"] and [(t["subject"], t["speed"], t["take"]) for t in ds.takes] == [
        ("s05", "slow", 2),
        ("s05", "slow", 3),
    ]
    assert ds.metadata["source"] == "dollar:xml_logs"
    r = runner.invoke(app, ["data", "import", str(root), "--subject", "s09", "--out", str(out)])
    assert r.exit_code == 2 and "no take with subject s09" in r.output
    mats = tmp_path / "letters"
    mats.mkdir()
    r = runner.invoke(app, ["data", "import", str(mats), "--speed", "slow", "--out", str(tmp_path / "p.npz")])
    assert r.exit_code == 2 and "not $1 gesture logs" in r.output
    h = " ".join(runner.invoke(app, ["data", "import", "--help"], env={"COLUMNS": "250"}).output.split())
    assert "dollar_unistroke/xml_logs --subject s05 --speed medium --takes 1-3" in h
    assert "A broken or hostile file is skipped with one line naming it and the rest of the folder imports" in h


def test_the_real_logs_s05_medium(shared):
    """The shared $1 logs: subject s05's medium takes are 16 gestures x 10 takes, none skipped,
    each take's wall clock later than the take before it of the same gesture."""
    root = shared / "data" / "dollar_unistroke" / "xml_logs"
    if not root.is_dir():
        pytest.skip(f"{root} not present")
    ds = dollar.import_dollar(root, subjects="s05", speeds="medium")
    assert len(ds.classes) == 16 and {ds.labels.count(c) for c in ds.classes} == {10}
    assert ds.metadata["files_skipped"] == 0 and ds.steps == 100
    assert {(t["subject"], t["speed"]) for t in ds.takes} == {("s05", "medium")}
    for c in ds.classes:
        recs = [t for t, label in zip(ds.takes, ds.labels) if label == c]
        assert [t["take"] for t in recs] == list(range(1, 11))
        when = [dt.datetime.fromisoformat(t["recorded_at"]) for t in recs]
        assert all(b > a for a, b in zip(when, when[1:])), c
        assert all(25 <= t["points"] <= 209 and t["duration_s"] > 0.1 for t in recs)
    assert np.all(np.isfinite(ds.trajectories)) and np.abs(ds.trajectories[:, :, 2] - TABLE_Z).min() < 1e-6


def test_each_subjects_speeds_are_its_sittings_in_the_order_recorded(tmp_path):
    """The later-sitting protocol's sittings: a subject's speed recorded first is sitting 0."""
    for speed, clock in (("slow", "9:55:00 PM"), ("medium", "9:50:00 PM"), ("fast", "10:01:00 PM")):
        for s in ("s05", "s07"):
            xml = take_xml(subject=s[1:], speed=speed).replace('TimeOfDay="9:53:43 PM"', f'TimeOfDay="{clock}"')
            write(tmp_path / s / speed / "arrow01.xml", xml)
    ds = dollar.import_dollar(tmp_path)
    got = {(r["subject"], r["speed"]): r["sitting"] for r in ds.takes}
    assert got == {(s, sp): k for s in ("s05", "s07") for sp, k in (("medium", 0), ("slow", 1), ("fast", 2))}
    from cernet_cli.data.provenance import take_sittings

    assert sorted(set(take_sittings(ds))) == [0, 1, 2]  # what calibration reads (leave one sitting out)
