"""The run folder's layout: the name of every file ``cernet train`` (and each run of ``cernet
sweep``) writes there, in one place.

    <run>/seed_NN.safetensors        one seed's weights (``seed_checkpoint``)
    <run>/seed_NN.json               its config and scores (``seed_config``)
    <run>/seed_NN.recognition.json   its recognition calibration (``recognition_file``)
    <run>/run.json                   the run's summary (``RUN_JSON``)
    <run>/resume.safetensors         the state a stopped run goes on from (``RESUME_STATE``) ...
    <run>/resume.json                ... and what names it (``RESUME_META``)
    <run>/.cernet.lock               held while a process writes the folder (``LOCK``)
    <sweep>/sweep.json               a sweep's summary, beside its run folders (``SWEEP_JSON``)

The ground floor (it imports nothing of cernet_cli), as ``files.py``: model/, training/,
inference/ and cli/ all name these files through it.  tests/test_file_homes.py refuses these
names spelled anywhere else in cernet_cli/.
"""

from __future__ import annotations

import os
from pathlib import Path

RUN_JSON = "run.json"
RESUME_STATE = "resume.safetensors"
RESUME_META = "resume.json"
LOCK = ".cernet.lock"
SWEEP_JSON = "sweep.json"
SEED_PREFIX = "seed_"
CHECKPOINT_GLOB = SEED_PREFIX + "*.safetensors"
CONFIG_GLOB = SEED_PREFIX + "*.json"  # seed configs, and the calibrations beside them
RECOGNITION_SUFFIX = ".recognition.json"

# The files a run folder holds: ``--overwrite`` and the sweep remove only these; a folder holding
# anything else is never cleared (``foreign_files``).
RUN_FILES = (
    CHECKPOINT_GLOB,
    CONFIG_GLOB,
    RUN_JSON,
    RESUME_STATE,
    RESUME_META,
    "*.tmp",
    "tmp*.safetensors",
    "tmp*.json",
    LOCK,
)


def seed_stem(seed: int) -> str:
    """``seed_NN``: a seed's checkpoint name without its suffix."""
    return f"{SEED_PREFIX}{int(seed):02d}"


def seed_checkpoint(folder: str | os.PathLike, seed: int) -> Path:
    """``<folder>/seed_NN.safetensors``."""
    return Path(folder) / (seed_stem(seed) + ".safetensors")


def seed_config(folder: str | os.PathLike, seed: int) -> Path:
    """``<folder>/seed_NN.json``."""
    return Path(folder) / (seed_stem(seed) + ".json")


def recognition_file(checkpoint: str | os.PathLike) -> Path:
    """The calibration beside a checkpoint: ``seed_NN.safetensors`` -> ``seed_NN.recognition.json``."""
    return Path(checkpoint).with_suffix(RECOGNITION_SUFFIX)


def is_seed_stem(stem: str) -> bool:
    """``seed_NN`` (digits after the prefix): not ``seed_NN.recognition`` nor another file."""
    return stem.startswith(SEED_PREFIX) and stem[len(SEED_PREFIX) :].isdigit()


def checkpoints(folder: str | os.PathLike) -> list[Path]:
    """The seed checkpoints (``seed_NN.safetensors``) in ``folder``, sorted."""
    return sorted(p for p in Path(folder).glob(CHECKPOINT_GLOB) if is_seed_stem(p.stem))


def seed_configs(folder: str | os.PathLike) -> list[Path]:
    """The seed configs (``seed_NN.json``, never a ``seed_NN.recognition.json``) in ``folder``, sorted."""
    return sorted(p for p in Path(folder).glob(CONFIG_GLOB) if is_seed_stem(p.stem))


def recognition_files(folder: str | os.PathLike) -> list[Path]:
    """The calibrations (``seed_NN.recognition.json``) in ``folder``, sorted."""
    return sorted(Path(folder).glob(SEED_PREFIX + "*" + RECOGNITION_SUFFIX))


def foreign_files(folder: str | os.PathLike) -> list[str]:
    """Names in ``folder`` that are not a cernet run's files (sub-folders included), sorted."""
    import fnmatch

    return sorted(p.name for p in Path(folder).iterdir() if p.is_dir() or not any(fnmatch.fnmatch(p.name, g) for g in RUN_FILES))
