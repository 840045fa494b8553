"""Where and how wide to compute: the intra-op thread policy and the device, one place for every command.

Thread policy (measured with ``python bench/threads.py``; README "Threads"): at this project's
sizes (batches of 26 letters, at most a few hundred units) every op is small, and intra-op threads
spend more time waiting for each other than computing.  On a 2-core machine beside one other busy
process, torch's default (one thread per core) ran training 10-19x slower than one thread.  So:

* one thread per process by default, always, for every command that computes;
* two or more only for a *large* batch (``work`` = units x sequences of one step >= ``LARGE_WORK``,
  e.g. multi-large with 10 seeds batched) **and** only while the machine is otherwise idle: the
  cores other processes keep busy are measured over a quarter second when the job starts
  (/proc/stat minus this process's own CPU time), and one thread is used per free core;
* ``--threads N`` (or ``OMP_NUM_THREADS``, or ``CERNET_THREADS``) overrides the choice.
"""

from __future__ import annotations

import os

from cernet_cli.readers import env_number

# units x sequences in one step at which a second thread starts to pay on an idle machine
LARGE_WORK = 50_000
FREE_ENOUGH = 0.25  # the share of a core that may be busy for it to count as free
# most threads one process asks for (--threads, CERNET_THREADS, OMP_NUM_THREADS): more are never
# faster at these sizes (bench/threads.py), and 100,000 ran out of memory starting them
MAX_THREADS = 256


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _busy_jiffies() -> tuple[int, int] | None:
    """(busy, total) jiffies of the whole machine since boot, from /proc/stat (Linux)."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = v[3] + (v[4] if len(v) > 4 else 0)  # idle + iowait
    return sum(v) - idle, sum(v)


def free_cores(interval: float = 0.25) -> float:
    """Cores not busy with *other* processes right now: the machine's busy time over a short
    interval (/proc/stat) minus this process's own CPU time; the 1-minute load average where
    /proc/stat is missing (it lags, and counts this process too)."""
    import time

    a, own0 = _busy_jiffies(), time.process_time()
    if a is None:
        try:
            return max(0.0, cpu_count() - os.getloadavg()[0])
        except (AttributeError, OSError):
            return 1.0
    time.sleep(interval)
    b, own1 = _busy_jiffies(), time.process_time()
    if b is None:
        return 1.0
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    wall = (b[1] - a[1]) / hz / max(1, os.cpu_count() or 1)  # seconds that passed
    others = max(0.0, (b[0] - a[0]) / hz - (own1 - own0)) / max(wall, 1e-3)
    return max(0.0, cpu_count() - others)


def choose_threads(work: int = 0, requested: int | None = None) -> tuple[int, str]:
    """(threads, why) for a job of ``work`` units x sequences per step."""
    if requested is not None:
        if not 1 <= requested <= MAX_THREADS:
            raise ValueError(f"threads must be in 1..{MAX_THREADS}, got {requested}")
        return int(requested), "--threads"
    for var in ("CERNET_THREADS", "OMP_NUM_THREADS"):
        if os.environ.get(var, "").strip():  # set: a whole number in range, or one line naming it
            return int(env_number(var, 1, 1, MAX_THREADS, whole=True, unset="cernet's thread policy")), var
    if work < LARGE_WORK:
        return 1, "small ops: one thread is fastest"
    # a core at least 3/4 free counts: the kernel threads of an idle machine (a few % busy) must
    # not make 1.97 free cores one
    n = max(1, min(cpu_count(), int(free_cores() + FREE_ENOUGH)))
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


def resolve_device(device: str = "auto") -> str:
    """``auto``: cuda when torch sees a GPU, else cpu; ``cuda`` without one is refused (ValueError)."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda but torch sees no GPU here; use --device cpu")
    return device
