"""One meaning per name.  "reference" was both what a model is scored against (now its ground
truth: ``data/truth.py``, ``--truth``; what the simulated person draws is ``--person-draws``) and
the released training rule's old name (now "release").  What is left in the package and the
built-in backends is the release's old name where older run folders, sweeps and states are read
back, and the refusals of the old spellings: each such line is listed here, so a new use of the
word fails this test."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (file, a part of the line): the lines allowed to say "reference"
ALLOWED = [
    # the release rule's old name: stored in older run folders, sweeps and resume states, read back
    ("cernet_cli/training/config.py", 'RENAMED_VALUES = {("rule", "reference"): "release", ("init", "reference"): "release"}'),
    ("cernet_cli/training/config.py", 'STORED_RELEASE = "reference"'),
    ("cernet_cli/training/config.py", 'the old name of the release ("reference")'),
    ("cernet_cli/training/config.py", "rule 'reference' is now 'release' (--rule release)"),
    ("cernet_cli/training/config.py", 'hold "reference", read as "release"'),
    ("cernet_cli/training/config.py", 'the release rule stored as "reference"'),
    ("cernet_cli/training/resume.py", 'the release rule stored as "reference"'),
    ("cernet_cli/training/sweep.py", "named its folders ``<preset>_reference...``"),
    ("cernet_cli/training/sweep.py", 'an older sweep.json: the release as "reference"'),
    ("cernet_cli/cli/train.py", "--rule reference: one line naming --rule release"),
    ("cernet_cli/model/kernels.py", '("bptt" | "reference", the release rule\'s stored'),
    # infer's --recipe took the release's settings by its old name
    ("cernet_cli/cli/infer.py", 'old_recipe.strip().lower() == "reference"'),
    # the old spelling of an option, declared hidden and refused with one line naming the new one
    ("cernet_cli/cli/generate.py", 'typer.Option("--reference", hidden=True)'),
    ("cernet_cli/cli/generate.py", 'refuse_renamed({"--reference": ("--truth", old_reference)})'),
    ("cernet_cli/cli/perturb.py", 'typer.Option("--reference", hidden=True)'),
    ("cernet_cli/cli/perturb.py", 'refuse_renamed({"--reference": ("--truth", old_reference)})'),
    ("cernet_cli/cli/record.py", 'typer.Option("--reference", hidden=True)'),
    ("cernet_cli/cli/record.py", 'refuse_renamed({"--reference": ("--person-draws", old_reference)})'),
    ("cernet_cli/cli/infer.py", 'typer.Option("--reference", hidden=True)'),
    ("cernet_cli/cli/infer.py", 'refuse_renamed({"--reference": ("--person-draws", old_reference), "--recipe"'),
]


def _lines_saying(word: str):
    for folder in ("cernet_cli", "backends"):
        for p in sorted((ROOT / folder).rglob("*")):
            if p.suffix not in (".py", ".toml", ".json", ".md", ".txt", ".xml", ".urdf") or "__pycache__" in p.parts:
                continue
            for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
                if word in line:
                    yield p.relative_to(ROOT).as_posix(), n, line.strip()


def test_reference_is_said_only_where_listed():
    """`grep -rn reference cernet_cli backends` finds only the release's old name read back and
    the old spellings refused; a line listed here that changed is named, to update the list."""
    unlisted = [
        f"{f}:{n}: {line}" for f, n, line in _lines_saying("reference") if not any(f == a and s in line for a, s in ALLOWED)
    ]
    assert unlisted == [], "a new use of 'reference' (what is scored against is the ground truth, 'truth'):\n" + "\n".join(
        unlisted
    )


def test_the_list_names_only_lines_that_exist():
    """The list only shrinks: an entry whose line is gone is taken out."""
    found = list(_lines_saying("reference"))
    stale = [(a, s) for a, s in ALLOWED if not any(f == a and s in line for f, _, line in found)]
    assert stale == []
