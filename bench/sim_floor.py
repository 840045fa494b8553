"""The simulated arm's floor for closed-loop DTW, and how much of a model's DTW is the model's own.

    python bench/sim_floor.py [--data ../shared/data/reachy_alphabet_26x100x3.npy] [--model RUN_DIR]

Replays the training letters themselves as targets through the same motion as ``generate``
(``robot.loop.play_through``: home, approach the first point, then one bounded move and
one measured position per step, as the DMP peer is played) and
scores what the arm drew against them with the paper's DTW: no model can draw closer than this
through the simulated arm.  With ``--model`` it also generates every letter (closed and open loop)
and scores both the measured path and the model's own predictions, which separates the model's
error from the arm's tracking lag.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(PAPER_DATA), help="a dataset path or 'builtin'")
    ap.add_argument("--model", help="a run folder: also score its generated letters and its predictions")
    a = ap.parse_args()
    from cernet_cli.data.dataset import load_dataset
    from cernet_cli.data.truth import truth_array
    from cernet_cli.metrics.dtw import dtw_table
    from cernet_cli.robot.loop import play_through, session
    from cernet_cli.robot.registry import make_backend

    ds = load_dataset(a.data)
    with session(make_backend("sim", {"seed": 0})) as robot:
        R = truth_array(ds, list(ds.classes), ds.steps)
        t = dtw_table(play_through(robot, R), R, list(ds.classes))
        print(f"replay floor ({a.data}): DTW {10 * t['mean']:.3f} ± {10 * t['sd']:.3f} x1e-1")
        if a.model:
            from cernet_cli.experiments.generate import generate
            from cernet_cli.model.memory import load_model

            mem = load_model(a.model)
            for closed in (True, False):
                g = generate(mem, robot, mem.classes, closed_loop=closed)
                Rg = truth_array(ds, g.labels, g.observed.shape[1])
                m, p = (dtw_table(x, Rg, g.labels)["mean"] for x in (g.observed, g.predictions))
                print(
                    f"{'closed' if closed else 'open'} loop: measured path {10 * m:.3f}, "
                    f"the model's predictions {10 * p:.3f} x1e-1"
                )


if __name__ == "__main__":
    main()
