"""What the benchmarks share: where the paper data are, the machine's matmul peak measured in the
same run, a training epoch's FLOPs, inference settings from a short spec, accuracy-vs-fraction text.

The scripts run as ``python bench/X.py`` and import it as ``from harness import ...``; their JSON
goes through ``cernet_cli.files.write_json`` (atomic, strict JSON), as the CLI's ``--json`` does.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PAPER_DATA = SHARED / "data" / "reachy_alphabet_26x100x3.npy"


def matmul_peak_gflops(n: int = 1024, reps: int = 20) -> float:
    """fp32 torch matmul peak on this machine now (GFLOP/s), with torch's current thread count."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(reps):
            a @ b
        best = min(best, (time.perf_counter() - t) / reps)
    return 2 * n**3 / best / 1e9


def train_flops_per_epoch(nodes, n_seq: int, steps: int, seeds: int, n_classes: int = 26, out_dim: int = 3) -> float:
    """Matmul FLOPs of one training epoch (forward with posterior, hand-written backward, weight grads)."""
    sq = sum(h * h for h in nodes)
    hh = sum(a * b for a, b in zip(nodes[:-1], nodes[1:]))
    o = out_dim * nodes[0]
    mac = 3 * sq + 6 * hh + 6 * o  # per step and sequence
    return 2.0 * mac * n_seq * steps * seeds + 4.0 * nodes[-1] * n_classes * n_seq * seeds


def infer_config(spec: str, **kw):
    """An InferConfig from ``optimizer:alpha_c:regen[:restarts[:init[:param]]]`` (param default raw)."""
    from cernet_cli.inference.config import InferConfig

    p = spec.split(":")
    return InferConfig(
        optimizer=p[0],
        alpha_c=float(p[1]),
        regen=p[2],
        restarts=int(p[3]) if len(p) > 3 else 1,
        init=p[4] if len(p) > 4 else "noise",
        param=p[5] if len(p) > 5 else "raw",
        **kw,
    )


def fractions(rows, key: str = "top1") -> str:
    """'25%:0.66 50%:0.96 ...' from accuracy-vs-fraction rows."""
    return " ".join(f"{r['fraction']:.0%}:{r[key]:.2f}" for r in rows)
