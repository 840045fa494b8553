"""How much of a disturbance reaches the path in closed loop: the network's feedback against the arm's servos.

    python bench/feedback_gain.py --runs runs/paper/A_bptt runs/paper/F_bptt [--scales 1,10,100]
        [--letters abcdefghijklmnopqrstuvwxyz] [--size 0.03] [--backend sim] [--json out.json]

For each run folder (its lowest-loss seed) and each scale k of the posterior update rates (alpha of
every layer times k; k = 1 is the model's own, the paper's Table I for a preset), on ``--backend``:
  offset  the paper's disturbance: the model is fed the measured position + SIZE along x over steps
          40-45 (the arm is not touched). Gain = the closed-loop path's peak deviation from its clean
          run / SIZE: 0 when the network ignores what it observes, ~1 when it follows it.
          Open-loop playback ignores observations (gain 0 by construction), so no column for it.
  push    the arm's tip pushed SIZE along x over the same steps: peak deviation and steps to come
          back within 5 mm, closed loop beside open-loop playback. Where the two agree, the arm's own
          position control does the recovering, not the network.
Every number is a mean over the letters (cernet_cli.experiments.perturb, the same code as
``cernet perturb``).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

from cernet_cli.experiments.perturb import perturb
from cernet_cli.files import write_json
from cernet_cli.metrics.recovery import Perturbation
from cernet_cli.model.memory import load_model
from cernet_cli.robot.loop import session
from cernet_cli.robot.registry import make_backend


def one(run: Path, scale: float, letters: str, size: float, backend: str) -> dict:
    mem = load_model(run)
    with torch.no_grad():
        mem.net.alpha.mul_(scale)
    labels = [l for l in letters if l in mem.classes]
    row = {"run": str(run), "preset": mem.net.cfg.preset, "alpha": [float(a) for a in mem.net.alpha], "scale": scale}
    for kind in ("offset", "push"):
        with session(make_backend(backend, {"seed": 0})) as robot:
            pr = perturb({"closed_loop": mem}, robot, labels, Perturbation(kind=kind, size=size, direction="x"))
        for mode, v in pr["modes"].items():
            s = v["summary"]
            row[f"{kind}_{mode}_peak_m"] = s["peak_deviation_mean"]
            row[f"{kind}_{mode}_recovery_steps"] = s["recovery_steps_mean"]
            row[f"{kind}_{mode}_dtw_m"] = v["dtw_unperturbed"]
    row["offset_gain"] = row["offset_closed_loop_peak_m"] / size
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", type=Path, required=True)
    ap.add_argument("--scales", default="1,10,100")
    ap.add_argument("--letters", default="abcdefghijklmnopqrstuvwxyz")
    ap.add_argument("--size", type=float, default=0.03)
    ap.add_argument("--backend", default="sim")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    print(
        f"{a.size * 100:.0f} cm along x over steps 40-45 on {a.backend}, {len(a.letters)} letters; load {os.getloadavg()[0]:.2f}"
    )
    print(
        f"{'run':28s}{'alpha x':>8s}{'offset gain':>12s}{'push peak cl/ol (cm)':>22s}{'push recovery cl/ol (steps)':>29s}"
        f"{'DTW clean cl (x1e-1)':>22s}"
    )
    for run in a.runs:
        for k in [float(v) for v in a.scales.split(",")]:
            r = one(run, k, a.letters, a.size, a.backend)
            rows.append(r)
            rec = [r[f"push_{m}_recovery_steps"] for m in ("closed_loop", "open_loop")]
            print(
                f"{str(run)[-28:]:28s}{k:8g}{r['offset_gain']:12.4f}"
                f"{100 * r['push_closed_loop_peak_m']:11.2f} /{100 * r['push_open_loop_peak_m']:6.2f}    "
                f"{'/'.join('-' if v is None else f'{v:.1f}' for v in rec):>25s}"
                f"{10 * r['offset_closed_loop_dtw_m']:22.3f}",
                flush=True,
            )
    print(f"load after: {os.getloadavg()[0]:.2f}")
    write_json(a.json, {"size_m": a.size, "backend": a.backend, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
