"""LeRobotDataset v3.0 export and import of a large recording: 1,000 episodes x 100 steps.

    OMP_NUM_THREADS=1 python bench/lerobot_io.py [--episodes 1000] [--steps 100] [--repeats 3] [--fk]

The dataset is a recording as `cernet record` writes it: tip positions, 7 joint positions,
commands and timestamps, 26 classes.  Prints the best of ``--repeats`` wall times of
``export_lerobot`` and ``import_lerobot`` (goal: under 5 s each), the folder's size, and, with
``--fk``, the import that computes the tip by forward kinematics (pinocchio, per frame) from the
joint states instead of reading it.  As a baseline from the same run: saving and loading the same
dataset as a cernet .npz.  Prints the load average, since the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from cernet_cli.files import write_json


def make_dataset(K: int, T: int):
    from cernet_cli.constants import LETTERS
    from cernet_cli.data.dataset import Dataset

    rng = np.random.default_rng(0)
    s = np.linspace(0, 1, T)[None, :, None]
    phase = rng.uniform(0, 2 * np.pi, (K, 1, 3))
    traj = np.array([0.3, 0.2, -0.35]) + 0.05 * np.sin(2 * np.pi * s + phase)
    joints = 0.5 * np.sin(2 * np.pi * s + rng.uniform(0, 2 * np.pi, (K, 1, 7)))
    return Dataset(
        traj,
        [LETTERS[k % 26] for k in range(K)],
        0.05,
        {"robot": "sim"},
        joints=joints,
        joint_names=[f"j{i}" for i in range(7)],
        commands=traj + 0.001,
        timestamps=np.tile(np.arange(T) * 0.05, (K, 1)),
    )


def best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fk", action="store_true", help="also time an import by forward kinematics (slow: per frame)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    from cernet_cli.data.dataset import load_dataset, save_dataset
    from cernet_cli.data.lerobot import export_lerobot, import_lerobot

    ds = make_dataset(a.episodes, a.steps)
    res = {"episodes": a.episodes, "steps": a.steps, "frames": a.episodes * a.steps, "load_before": os.getloadavg()}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        n = iter(range(10**6))
        res["export_s"], out = best_of(lambda: export_lerobot(ds, tmp / f"lr{next(n)}"), a.repeats)
        res["import_s"], back = best_of(lambda: import_lerobot(out), a.repeats)
        assert np.array_equal(back.trajectories, ds.trajectories) and back.labels == ds.labels
        res["folder_mb"] = du(out) / 2**20
        res["npz_save_s"], npz = best_of(lambda: save_dataset(ds, tmp / "d.npz"), a.repeats)
        res["npz_load_s"], _ = best_of(lambda: load_dataset(npz), a.repeats)
        if a.fk:
            urdf = Path(__file__).resolve().parents[1] / "backends" / "sim" / "reachy2021_left_arm.urdf"
            from cernet_backends.reachy2021 import JOINTS

            ds.joint_names = list(JOINTS)
            fk_out = export_lerobot(ds, tmp / "fk")
            res["import_fk_s"], _ = best_of(lambda: import_lerobot(fk_out, urdf=urdf, tip_frame="left_tip"), 1)
    res["load_after"] = os.getloadavg()
    print(
        f"LeRobot v3.0, {a.episodes} episodes x {a.steps} steps ({res['frames']:,} frames, 7 joints, commands, "
        f"timestamps), best of {a.repeats}:"
    )
    print(f"  export  {res['export_s']:.3f} s   (goal < 5 s)   folder {res['folder_mb']:.1f} MB")
    print(f"  import  {res['import_s']:.3f} s   (goal < 5 s)")
    if a.fk:
        print(f"  import by forward kinematics  {res['import_fk_s']:.3f} s")
    print(
        f"  baseline, cernet .npz: save {res['npz_save_s']:.3f} s, load {res['npz_load_s']:.3f} s "
        f"(export/save {res['export_s'] / res['npz_save_s']:.1f}x, import/load {res['import_s'] / res['npz_load_s']:.1f}x)"
    )
    print(
        "  load average before {:.2f} {:.2f} {:.2f}, after {:.2f} {:.2f} {:.2f}".format(*res["load_before"], *res["load_after"])
    )
    write_json(a.json, res)
    return res


if __name__ == "__main__":
    main()
