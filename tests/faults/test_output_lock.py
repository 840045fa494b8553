"""A second command writing into an output folder another cernet process is writing is refused at
once with one line, and the folder is left as it was (issue 42, item 7): generate, perturb, infer
and evaluate hold their --out as train and record hold theirs."""

import pytest
from conftest import invoke, one_line_error

from cernet_cli.files import output_lock
from cernet_cli.run_layout import LOCK


def _args(cmd, model_dir, data_file, out):
    return {
        "generate": ["generate", "--model", model_dir, "--letters", "a", "--out", out],
        "perturb": ["perturb", "--model", model_dir, "--letters", "a", "--out", out],
        "infer": ["infer", "--model", model_dir, "--letters", "a", "--letter-trials", 1, "--out", out],
        "evaluate": ["evaluate", model_dir, "--data", data_file, "--no-dmp", "--perturb", "none", "--out", out],
    }[cmd]


@pytest.mark.parametrize("cmd", ["generate", "perturb", "infer", "evaluate"])
def test_a_second_writer_of_an_output_folder_is_refused(cmd, model_dir, data_file, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("kept")
    with output_lock(out / LOCK, "another command"):  # as a first `cernet generate --out out` would hold it
        line = one_line_error(invoke(*_args(cmd, model_dir, data_file, out)))
    assert "being written by another cernet process" in line and str(out) in line
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"] and (out / "mine.txt").read_text() == "kept"


def test_the_folder_is_free_again_once_a_command_ends(model_dir, tmp_path):
    out = tmp_path / "gen"
    for _ in range(2):  # the first run's lock is gone when it ends: the second writes too
        r = invoke(*_args("generate", model_dir, None, out))
        assert r.exit_code == 0, r.output
    assert (out / "generated.npz").exists() and not (out / LOCK).exists()


def test_a_model_still_training_says_so(model_dir, tmp_path):
    """generate --model RUN while cernet train writes RUN (issue 42, item 8): before its first
    checkpoint, one line saying it is still training; once one is saved, its best-so-far is used."""
    import shutil

    run = tmp_path / "run"
    run.mkdir()
    with output_lock(run / LOCK, "cernet train"):
        line = one_line_error(invoke("generate", "--model", run, "--letters", "a", "--out", tmp_path / "g1"))
        assert "still training" in line and "no checkpoint yet" in line
        for p in model_dir.glob("seed_*"):  # its first checkpoint is saved
            shutil.copy(p, run / p.name)
        r = invoke("generate", "--model", run, "--letters", "a", "--out", tmp_path / "g2")
        assert r.exit_code == 0, r.output
    line = one_line_error(invoke("generate", "--model", tmp_path / "g1", "--letters", "a", "--out", tmp_path / "g3"))
    assert "still training" not in line  # an empty folder nobody writes is no model, as before
