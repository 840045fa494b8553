"""Renamed options of generate, perturb and record: the old spelling ``--reference`` is refused
with one line naming the new one (``--truth``: what a generated letter is scored against;
``--person-draws``: what the simulated person draws), before any model, robot or file is touched;
``--help`` shows only the new spelling."""

import pytest
from typer.testing import CliRunner

from cernet_cli.cli import app

runner = CliRunner()


@pytest.mark.parametrize(
    "command, new, needs_model",
    [("generate", "--truth", True), ("perturb", "--truth", True), ("record", "--person-draws", False)],
)
def test_reference_is_refused_with_one_line_naming_the_new_option(tmp_path, command, new, needs_model):
    args = [command, *(["--model", str(tmp_path / "no_model")] if needs_model else []), "--out", str(tmp_path / "out")]
    r = runner.invoke(app, [*args, "--reference", "builtin"])
    assert r.exit_code == 2, r.output
    assert [x for x in r.output.splitlines() if x.strip()] == [f"error: --reference is now {new}: {new} builtin"]
    assert not (tmp_path / "out").exists()  # refused before anything was written
    r = runner.invoke(app, [command, "--help"], env={"COLUMNS": "200"})
    assert new in r.output and "--reference" not in r.output


@pytest.mark.parametrize("command", ["record", "infer", "generate", "perturb", "evaluate"])
def test_help_calls_a_recorded_example_a_take(command):
    """ "take" names a recorded example in the commands' help ("demonstration" and "demo" did too;
    `cernet demo` is the demo command, another thing)."""
    r = runner.invoke(app, [command, "--help"], env={"COLUMNS": "400"})
    assert r.exit_code == 0
    text = r.output.replace("demonstrations.npz", "")  # the file name a recording folder keeps, so that older ones resume
    assert "demonstration" not in text.lower() and "training demo " not in text
