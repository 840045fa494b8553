"""The simulated arm's floor for closed-loop DTW, and how much of a model's DTW is the model's own.

    python bench/sim_floor.py [--data ../shared/data/reachy_alphabet_26x100x3.npy] [--model RUN_DIR]

Replays the training letters themselves as targets through the same loop that ``generate`` uses
(home, approach the first point, then one bounded move and one measured position per step) and
scores what the arm drew against them with the paper's DTW: no model can draw closer than this
through the simulated arm.  With ``--model`` it also generates every letter (closed and open loop)
and scores both the measured path and the model's own predictions, which separates the model's
error from the arm's tracking lag.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import PAPER_DATA  # noqa: E402


def replay(ds, robot) -> np.ndarray:
    from cernet_cli.data.reference import reference_array
    from cernet_cli.robot.loop import ControlLoop
    R = reference_array(ds, list(ds.classes), ds.steps)
    obs = np.zeros_like(R)
    loop = ControlLoop(robot, None)
    for b in range(len(R)):
        loop.home()
        loop.observe()
        for _ in range(20):                               # the approach generate() makes
            if np.linalg.norm(loop.last_obs - R[b, 0]) < 1e-3:
                break
            loop.move(R[b, 0])
            loop.observe()
        loop.reset_clock()
        for t in range(R.shape[1]):
            loop.move(R[b, t])
            obs[b, t] = loop.observe()
    return obs, R


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(PAPER_DATA), help="a dataset path or 'builtin'")
    ap.add_argument("--model", help="a run folder: also score its generated letters and its predictions")
    a = ap.parse_args()
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.metrics.dtw import dtw_table
    from cernet_cli.robot.loop import session
    from cernet_cli.robot.registry import make_backend
    ds = load_dataset(a.data)
    with session(make_backend("sim", {"seed": 0})) as robot:
        obs, R = replay(ds, robot)
        t = dtw_table(obs, R, list(ds.classes))
        print(f"replay floor ({a.data}): DTW {10 * t['mean']:.3f} ± {10 * t['sd']:.3f} x1e-1")
        if a.model:
            from cernet_cli.data.reference import reference_array
            from cernet_cli.experiments.generate import generate
            from cernet_cli.model.memory import load_model
            mem = load_model(a.model)
            for closed in (True, False):
                g = generate(mem, robot, mem.classes, closed_loop=closed)
                Rg = reference_array(ds, g.labels, g.observed.shape[1])
                m, p = (dtw_table(x, Rg, g.labels)["mean"] for x in (g.observed, g.predictions))
                print(f"{'closed' if closed else 'open'} loop: measured path {10 * m:.3f}, "
                      f"the model's predictions {10 * p:.3f} x1e-1")


if __name__ == "__main__":
    main()
