"""Per-step latency of live inference, and the batched 260-trial run against its FLOP floor.

1. One live trial (``Recogniser``, batch 1) with multi-large (F) and the paper's settings
   (W = 50, 15 iterations, every step), torch path and numba kernel: wall and CPU (thread) time
   of every step t = 0..99; p50/p99 over all steps and over the steps with a full window
   (t >= W), against the 50 ms control period (the paper: <= 130 ms).
2. The batched run (``--trials`` per letter, default 10 -> 260 trials) with the same settings:
   wall time, against the floor = FLOPs it needs / fp32 matmul peak measured in this run.
3. ``--synthesis SETTINGS``: live recognition by synthesis (``SynthesisRecogniser``, the default
   recogniser, with the model's calibration: per-demo hypotheses), one observation per call, for
   each setting of the online C refinement (``STEPS:TOP:PRIOR``, ``0`` = off; inference/refine.py),
   over ``--synthesis-trials`` trials of the model's training data (``--data``): wall and CPU
   time per step, p50/p99/max, against the issue's 10 ms.

    python bench/infer_latency.py --model runs/pbd3_E --kernels '' --trials 0 --synthesis 0,1:3:0.01

    python bench/infer_latency.py --model runs/F --json bench/results/infer_latency.json
    python bench/infer_latency.py --preset F          # untrained weights: timing does not depend on them

FLOPs per network step and trial, counted from the equations (multiply-add = 2 FLOPs):
forward 2*(sum_n H_n^2 + sum_n H_n H_{n+1} + H_top K + D H_0), backward the same matrix
products transposed (no weight gradients are needed for dL/dC), with posterior feedback twice
the (H_n H_{n+1} + D H_0) terms more in each direction.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA, matmul_peak_gflops  # noqa: E402

from cernet_cli.files import write_json  # noqa: E402


def flops_per_step(cfg, feedback: bool) -> float:
    h, D = cfg.nodes, cfg.output_dim
    fwd = sum(n * n for n in h) + sum(a * b for a, b in zip(h[:-1], h[1:])) + D * h[0]  # C W_c^T: once per window, not counted
    if feedback:
        fwd += sum(a * b for a, b in zip(h[:-1], h[1:])) + D * h[0]
    return 2 * 2 * fwd  # forward + backward, 2 FLOPs per multiply-add


def live_trial(mem, cfg, traj):
    from cernet_cli.inference.reconstruction import Recogniser

    rec = Recogniser(mem, cfg, T=len(traj))
    wall, cpu = [], []
    for x in traj:
        c0, w0 = time.thread_time(), time.perf_counter()
        rec.observe(x)
        wall.append((time.perf_counter() - w0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
    return np.array(wall), np.array(cpu)


def synthesis_live(mem, settings: str, data, n_trials: int) -> dict:
    """Per-step wall / CPU time of live synthesis with each refinement setting (0 = off)."""
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.inference.calibration import calibration_for
    from cernet_cli.inference.config import InferConfig
    from cernet_cli.inference.recognisers import SynthesisRecogniser

    train = load_dataset(data) if data else None
    out = {}
    for s in settings.split(","):
        kw = {}
        if s != "0":
            steps, top, prior = s.split(":")
            kw = {"refine": int(steps), "refine_top": int(top), "refine_prior": float(prior)}
        cfg = InferConfig(**kw)
        cal = calibration_for(mem, InferConfig(), train, save=True)  # the default's: hypotheses, temperature
        trajs = train.trajectories if train is not None else np.random.default_rng(0).uniform(0.1, 0.4, (3, 100, 3))
        wall, cpu, build = [], [], []
        for i, traj in enumerate(trajs[: n_trials + 1]):
            t0 = time.perf_counter()
            rec = SynthesisRecogniser(mem, cfg, len(traj), cal)
            build.append((time.perf_counter() - t0) * 1e3)
            w, c = [], []
            for x in traj:
                c0, w0 = time.thread_time(), time.perf_counter()
                rec.observe(x)
                w.append((time.perf_counter() - w0) * 1e3)
                c.append((time.thread_time() - c0) * 1e3)
            if i:  # the first trial warms up (numba cache load)
                wall += w
                cpu += c
        r = {
            "config": kw,
            "steps": len(wall),
            "wall_ms": pct(np.array(wall)),
            "cpu_ms": pct(np.array(cpu)),
            "build_ms": float(np.median(build[1:])),
            "hypotheses": int(len(rec.hyp.C)),
            "steps_over_10ms_wall": int((np.array(wall) > 10).sum()),
            "steps_over_10ms_cpu": int((np.array(cpu) > 10).sum()),
        }
        out[s] = r
        print(
            f"synthesis live, refine {s}: wall p50 {r['wall_ms']['p50']:.2f} p99 {r['wall_ms']['p99']:.2f} max "
            f"{r['wall_ms']['max']:.1f} ms; CPU p50 {r['cpu_ms']['p50']:.2f} p99 {r['cpu_ms']['p99']:.2f} max "
            f"{r['cpu_ms']['max']:.1f} ms over {r['steps']} steps ({r['hypotheses']} hypotheses); steps > 10 ms: "
            f"wall {r['steps_over_10ms_wall']}, CPU {r['steps_over_10ms_cpu']}",
            flush=True,
        )
    return out


def pct(a):
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None, help="a trained run folder (default: untrained --preset)")
    ap.add_argument("--preset", default="F")
    ap.add_argument("--regen", default="open", help="zero | open | feedback")
    ap.add_argument("--batch-regen", default="zero", help="regeneration of the batched run (default: zero)")
    ap.add_argument("--kernels", default="numba,torch")
    ap.add_argument("--trials", type=int, default=10, help="per letter for the batched run (0: skip it)")
    ap.add_argument("--batch-steps", type=int, default=100, help="steps of the batched run to time (extrapolated to 100)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument(
        "--synthesis",
        default=None,
        help="time live synthesis with these refinement settings (STEPS:TOP:PRIOR comma-separated, 0 = off), e.g. 0,1:3:0.01",
    )
    ap.add_argument("--synthesis-trials", type=int, default=5)
    ap.add_argument("--data", default=None, help="--synthesis: the model's training data (calibration, trials)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

    from cernet_cli.inference.config import InferConfig
    from cernet_cli.inference.reconstruction import infer_batch
    from cernet_cli.model.memory import MotorMemory, load_model
    from cernet_cli.model.network import CERNet, ModelConfig

    if a.model:
        mem = load_model(a.model)
    else:
        cfg = ModelConfig.from_preset(a.preset)
        mem = MotorMemory(
            CERNet(cfg, 1, generator=torch.Generator().manual_seed(0)),
            {"classes": list("abcdefghijklmnopqrstuvwxyz"), "scaler": {"lo": -0.5, "hi": 0.5}, "steps": 100},
        )
    trajs = np.load(PAPER_DATA) if PAPER_DATA.exists() else np.random.default_rng(0).uniform(0.1, 0.4, (26, 100, 3))
    out = {
        "model": a.model or f"untrained {a.preset}",
        "nodes": mem.config.nodes,
        "regen": a.regen,
        "window": 50,
        "iters": 15,
        "every": 1,
        "control_period_ms": 50.0,
        "paper_ms": 130.0,
        "load_avg": os.getloadavg(),
        "live": {},
    }
    for kernel in filter(None, a.kernels.split(",")):
        cfg = InferConfig(window=50, iters=15, every=1, regen=a.regen, optimizer="adam", alpha_c=0.025, kernel=kernel)
        if kernel == "numba":
            live_trial(mem, cfg, trajs[0][:3])  # compile
        wall, cpu = live_trial(mem, cfg, trajs[1])
        full = slice(50, None)
        r = {
            "wall_ms": pct(wall),
            "cpu_ms": pct(cpu),
            "wall_ms_full_window": pct(wall[full]),
            "cpu_ms_full_window": pct(cpu[full]),
            "per_step_wall_ms": wall.round(2).tolist(),
            "per_step_cpu_ms": cpu.round(2).tolist(),
            "steps_over_50ms_wall": int((wall > 50).sum()),
            "steps_over_50ms_cpu": int((cpu > 50).sum()),
        }
        out["live"][kernel] = r
        print(
            f"live {kernel:5s} per step: wall p50 {r['wall_ms']['p50']:.1f} p99 {r['wall_ms']['p99']:.1f} ms, "
            f"CPU p50 {r['cpu_ms']['p50']:.1f} p99 {r['cpu_ms']['p99']:.1f} ms; full window (t>=50) CPU "
            f"p50 {r['cpu_ms_full_window']['p50']:.1f} p99 {r['cpu_ms_full_window']['p99']:.1f}; "
            f"steps > 50 ms: wall {r['steps_over_50ms_wall']}, CPU {r['steps_over_50ms_cpu']}",
            flush=True,
        )
    if a.trials:
        labels = np.repeat(np.arange(26), a.trials)
        obs = trajs[labels] + np.random.default_rng(0).normal(0, 0.005, (len(labels), 100, 3))
        T = a.batch_steps
        cfg = InferConfig(window=50, iters=15, every=1, regen=a.batch_regen, optimizer="adam", alpha_c=0.025)
        peak = matmul_peak_gflops() * 1e9
        c0, t0 = time.process_time(), time.perf_counter()
        res = infer_batch(mem, obs[:, :T], cfg)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        flops = res.window_steps * flops_per_step(mem.config, a.batch_regen == "feedback")
        floor = flops / peak
        out["batch"] = {
            "trials": len(labels),
            "steps": T,
            "regen": a.batch_regen,
            "wall_s": wall,
            "cpu_s": cpu,
            "network_steps": res.window_steps,
            "flops": flops,
            "matmul_peak_gflops": peak / 1e9,
            "floor_s": floor,
            "wall_over_floor": wall / floor,
            "threads": a.threads,
        }
        print(
            f"batched {len(labels)} trials x {T} steps: wall {wall:.1f} s (CPU {cpu:.1f} s); "
            f"{flops / 1e12:.2f} TFLOP at the measured matmul peak {peak / 1e9:.0f} GFLOP/s = floor {floor:.1f} s "
            f"-> {wall / floor:.1f}x the floor",
            flush=True,
        )
    if a.synthesis:
        out["synthesis_live"] = synthesis_live(mem, a.synthesis, a.data, a.synthesis_trials)
    write_json(a.json, out)


if __name__ == "__main__":
    main()
