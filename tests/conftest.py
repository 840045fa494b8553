"""Shared test fixtures."""

import signal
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


@pytest.fixture(scope="session")
def paper_aco(tmp_path_factory):
    """Preset D trained for 120 epochs (seed 0) on the paper's letters a, c, o, once per session
    (``helpers.train_paper_aco``): ``(root, dataset)`` with ``root/model`` and ``root/train.npz``.
    Shared by test_recognition_synthesis and test_infer_cli (one training instead of one per
    module); read-only: a test writes its outputs under its own tmp_path."""
    from helpers import PAPER_DATA, train_paper_aco

    if not PAPER_DATA.exists():
        pytest.skip(f"paper data {PAPER_DATA} not found")
    torch.manual_seed(0)
    root = tmp_path_factory.mktemp("paper_aco")
    return root, train_paper_aco(root, epochs=120)


@pytest.fixture(autouse=True, scope="session")
def ctrl_c_as_in_a_terminal():
    """A shell starts a background job (``pytest ... &``, ``nohup``) with Ctrl-C ignored; cernet
    then leaves SIGINT alone (as it should for a background job), and the tests that send one
    (tests/faults) would see it ignored.  Give the session the handler a terminal's Python has."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        yield
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    else:
        yield


SLOW_TESTS = Path(__file__).with_name("slow_tests.txt")


def pytest_collection_modifyitems(config, items):
    """The tests listed in slow_tests.txt (measured at >= 2 s) are marked ``slow``: the fast lane
    (``bash scripts/test.sh --fast``) leaves them out, the full suite runs them."""
    listed = {ln.strip() for ln in SLOW_TESTS.read_text().splitlines() if ln.strip() and not ln.startswith("#")}
    for item in items:
        if item.nodeid in listed:
            item.add_marker(pytest.mark.slow)
