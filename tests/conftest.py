"""Shared test fixtures."""

from pathlib import Path

import pytest
import torch

# The tests run many tiny tensor ops: one thread avoids OpenMP spin-waiting, which on a shared
# 2-core machine makes them several times slower (seen here: 15 s vs 200 s for test_training).
torch.set_num_threads(1)

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture
def shared() -> Path:
    """The ../shared folder beside the repository (the paper's data); skips the test when absent."""
    if not SHARED.is_dir():
        pytest.skip(f"{SHARED} not present")
    return SHARED
