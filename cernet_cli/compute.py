"""Where and how wide to compute: the intra-op thread policy and the device, one place for every command.

Thread policy (measured with ``python bench/threads.py``; README "Threads"): at this project's
sizes (batches of 26 letters, at most a few hundred units) every op is small, and intra-op threads
spend more time waiting for each other than computing.  On a 2-core machine beside one other busy
process, torch's default (one thread per core) ran training 10-19x slower than one thread.  So:

* one thread per process by default, always, for every command that computes;
* two or more only for a *large* batch (``work`` = units x sequences of one step >= ``LARGE_WORK``,
  e.g. multi-large with 10 seeds batched) **and** only while the machine is otherwise idle (the
  1-minute load average leaves at least a core free per extra thread);
* ``--threads N`` (or ``OMP_NUM_THREADS``, or ``CERNET_THREADS``) overrides the choice.
"""

from __future__ import annotations

import os

# units x sequences in one step at which a second thread starts to pay on an idle machine
LARGE_WORK = 50_000


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def free_cores() -> float:
    """Cores not busy with other processes, from the 1-minute load average."""
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):
        return 1.0
    return max(0.0, cpu_count() - load)


def choose_threads(work: int = 0, requested: int | None = None) -> tuple[int, str]:
    """(threads, why) for a job of ``work`` units x sequences per step."""
    if requested is not None:
        if requested < 1:
            raise ValueError(f"threads must be >= 1, got {requested}")
        return int(requested), "--threads"
    for var in ("CERNET_THREADS", "OMP_NUM_THREADS"):
        v = os.environ.get(var, "").strip()
        if v.isdigit() and int(v) >= 1:
            return int(v), var
    if work < LARGE_WORK:
        return 1, "small ops: one thread is fastest"
    n = max(1, min(cpu_count(), int(free_cores())))
    return n, ("large batch on an idle machine" if n > 1 else "large batch, but the machine is busy")


def apply_threads(work: int = 0, requested: int | None = None) -> int:
    """Set torch's intra-op threads by the policy above; returns the number set."""
    import torch
    n, _ = choose_threads(work, requested)
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n


def model_work(nodes, seeds: int = 1, sequences: int = 26) -> int:
    """Units x sequences of one step: the size the policy looks at."""
    return int(sum(nodes)) * int(seeds) * int(sequences)
