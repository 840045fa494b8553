"""What live Rerun logging costs per control step, measured in the generation loop.

    python bench/viz_overhead.py [--model runs/F] [--letters abcde] [--reps 3] [--rerun save:/tmp/x.rrd]

Runs closed-loop generation on the `sim` backend (as fast as it goes) with the viz off and with
``--rerun`` (default: save to a temporary .rrd), alternating off/on ``--reps`` times in the same
process, and prints per step: the loop time with the viz off and on (wall median and mean over
the steps, the first step of each letter left out: it follows the approach move; and the CPU time
of the whole process, Rerun's threads included, which other load on the machine does not
inflate), their difference, and the
time spent inside the viz hook itself (wall and this thread's CPU; Rerun encodes and writes on
its own threads).  Without --model a small E-preset network is trained for a few epochs on the
built-in alphabet (the network's quality does not change what logging costs).  Goal: < 2 ms.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from cernet_backends.sim import SimBackend
from cernet_cli.data.dataset import load_dataset
from cernet_cli.experiments.generate import LiveOptions, generate
from cernet_cli.model.memory import load_model
from cernet_cli.robot.loop import session
from cernet_cli.viz.logger import VizConfig, open_viz
from cernet_cli.viz.loop import LoopViz


def one_run(mem, labels, steps, spec, truth, horizon, future_every):
    stamps, hook_wall, hook_cpu = [], [], []
    with session(SimBackend()) as be:
        vz = open_viz(spec, config=VizConfig(classes=mem.classes))
        hook = LoopViz(vz, be, truth=truth, horizon=horizon, future_every=future_every) if vz.enabled else None

        def on_step(label, t, rec):
            stamps.append((label, time.perf_counter(), time.process_time()))
            if hook is not None:
                w, c = time.perf_counter(), time.thread_time()
                hook.on_step(label, t, rec)
                hook_wall.append(time.perf_counter() - w)
                hook_cpu.append(time.thread_time() - c)

        generate(mem, be, labels, steps=steps, options=LiveOptions(on_step=on_step))
        t0 = time.perf_counter()
        vz.close()
        close_s = time.perf_counter() - t0
    per, cpu = [], []
    for a, b in zip(stamps[:-1], stamps[1:]):
        if a[0] == b[0]:  # same letter: one full loop step apart
            per.append(b[1] - a[1])
            cpu.append(b[2] - a[2])
    return np.array(per), np.array(cpu), np.array(hook_wall), np.array(hook_cpu), close_s


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=None, help="a run folder (default: train a small E model now)")
    ap.add_argument("--letters", default="abcde")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--rerun", default=None, help="sink to measure (default: save to a temporary .rrd)")
    ap.add_argument("--horizon", type=int, default=20, help="future prediction length drawn by the viz")
    ap.add_argument("--future-every", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="cernet-viz-bench-"))
    if args.model is None:
        from cernet_cli.training.config import TrainConfig
        from cernet_cli.training.loop import train

        print("training a small E-preset model (5 epochs) on the built-in alphabet ...")
        train(TrainConfig(preset="E", seeds=1, epochs=5), "builtin", out=tmp / "model")
        args.model = tmp / "model"
    mem = load_model(args.model)
    labels = [c for c in args.letters if c in mem.classes]
    ref = load_dataset("builtin").first_per_class()
    spec = args.rerun or f"save:{tmp / 'bench.rrd'}"
    one_run(mem, labels[:1], 20, "off", ref, args.horizon, args.future_every)  # warm up
    one_run(mem, labels[:1], 20, spec, ref, args.horizon, args.future_every)
    off, on, off_cpu, on_cpu, hw, hc, closes = [], [], [], [], [], [], []
    for _ in range(args.reps):
        p, c, *_ = one_run(mem, labels, args.steps, "off", ref, args.horizon, args.future_every)
        off.append(p)
        off_cpu.append(c)
        p, c, w, h, cl = one_run(mem, labels, args.steps, spec, ref, args.horizon, args.future_every)
        on.append(p)
        on_cpu.append(c)
        hw.append(w)
        hc.append(h)
        closes.append(cl)
    off, on, off_cpu, on_cpu, hw, hc = (np.concatenate(v) * 1e3 for v in (off, on, off_cpu, on_cpu, hw, hc))
    n = len(labels) * args.steps
    print(
        f"generation loop on sim, {len(labels)} letters x {args.steps} steps, {args.reps} reps each, "
        f"preset {mem.config.preset}, --rerun {spec}"
    )
    print(
        f"  loop step, viz off : wall median {np.median(off):.3f} ms, mean {off.mean():.3f} ms; "
        f"CPU of the process (all threads) median {np.median(off_cpu):.3f} ms, mean {off_cpu.mean():.3f} ms"
    )
    print(
        f"  loop step, viz on  : wall median {np.median(on):.3f} ms, mean {on.mean():.3f} ms; "
        f"CPU of the process (all threads) median {np.median(on_cpu):.3f} ms, mean {on_cpu.mean():.3f} ms"
    )
    print(
        f"  difference         : wall median {np.median(on) - np.median(off):.3f} ms, mean {on.mean() - off.mean():.3f} ms; "
        f"CPU median {np.median(on_cpu) - np.median(off_cpu):.3f} ms, mean {on_cpu.mean() - off_cpu.mean():.3f} ms"
        f"  (goal < 2 ms; the means include each run's one-time setup: URDF, arm model, first imports)"
    )
    print(
        f"  inside the hook    : median {np.median(hw):.3f} ms wall, {np.median(hc):.3f} ms CPU of this thread; "
        f"p95 {np.percentile(hw, 95):.3f} ms wall (future prediction every {args.future_every} steps, "
        f"{args.horizon} long)"
    )
    print(f"  close (flush)      : {np.mean(closes) * 1e3:.1f} ms per run of {n} steps")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
