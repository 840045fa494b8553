"""LeRobot metadata that lies or asks for too much (issue 42, items 9 and 12): meta/info.json's
totals that are not the dataset's, and a data_path whose format spec would build a huge string,
are refused with one line before anything large is made."""

import json

import pytest
from conftest import invoke, one_line_error

from cernet_cli.data.dataset import load_dataset
from cernet_cli.data.lerobot import LeRobotError, export_lerobot, import_lerobot

pytestmark = [pytest.mark.faults, pytest.mark.timeout(120)]


@pytest.fixture
def folder(data_file, tmp_path):
    return export_lerobot(load_dataset(data_file), tmp_path / "lr")


def _edit(root, **changes):
    info = json.loads((root / "meta/info.json").read_text())
    info.update(changes)
    (root / "meta/info.json").write_text(json.dumps(info))
    return info


def test_the_export_reads_back_with_its_totals(folder):
    info = json.loads((folder / "meta/info.json").read_text())
    ds = import_lerobot(folder)
    assert info["total_episodes"] == len(ds) and info["total_frames"] == len(ds) * ds.steps


@pytest.mark.parametrize(
    "change, words",
    [
        (lambda i: {"total_frames": i["total_frames"] + 1}, "total_frames is"),  # 601 for 600
        (lambda i: {"total_frames": i["total_frames"] - 1}, "total_frames is"),
        (lambda i: {"total_episodes": 10**12}, "total_episodes is 1,000,000,000,000"),
        (lambda i: {"total_episodes": 1e12}, "total_episodes must be"),
        (lambda i: {"total_episodes": i["total_episodes"] + 1}, "total_episodes is"),
        (lambda i: {"total_frames": -1}, "total_frames must be"),
    ],
)
def test_totals_that_are_not_the_datasets_are_refused(folder, tmp_path, change, words):
    # before: accepted without a word (the docs say a mismatch is refused)
    info = json.loads((folder / "meta/info.json").read_text())
    _edit(folder, **change(info))
    line = one_line_error(invoke("data", "import", folder, "--out", tmp_path / "x.npz"))
    assert words in line and "info.json" in line
    assert not (tmp_path / "x.npz").exists()


@pytest.mark.parametrize(
    "template",
    [
        "data/chunk-{chunk_index:0999999999d}/file-{file_index:03d}.parquet",  # ~1 GB string before
        "data/chunk-{chunk_index:>99999999}/file-{file_index:03d}.parquet",
        "data/chunk-{chunk_index:.99999999f}/file-{file_index:03d}.parquet",
        "data/chunk-{chunk_index:{file_index}}/file-{file_index:03d}.parquet",
        "data/" + "x" * 100_000 + "/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
    ],
)
def test_a_huge_format_spec_is_refused_before_formatting(folder, template):
    # before: str.format built the ~1 GB path, and only then was it found outside the folder
    _edit(folder, data_path=template)
    with pytest.raises(LeRobotError, match="data_path"):
        import_lerobot(folder)
    line = one_line_error(invoke("data", "info", folder))
    assert "data_path" in line and len(line) < 400


def test_plain_widths_still_read(folder):
    (folder / "data/chunk-000").rename(folder / "data/chunk-00000")
    _edit(folder, data_path="data/chunk-{chunk_index:05d}/file-{file_index:03d}.parquet")
    assert len(import_lerobot(folder)) == 3
