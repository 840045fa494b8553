"""`python bench/prefix_knn.py`: how well could a recogniser that knows how the person varies
rank right above wrong at a prefix?  A k-nearest-neighbour estimate of p(class | prefix).

`cernet infer` knows a letter from its training takes only. This bench gives a nearest-neighbour
classifier (DTW, dtaidistance, positions in metres, on the first 25 % / 50 % of each trial) a large
labelled sample of the person instead, and reports its Top-1 and the AUROC of its p(top class)
(the fraction of the k nearest of that class; correct against not, `cernet_cli.metrics.calibration.auroc`):

* ``--sim N`` (default 200): the queries are the bench's built-in-alphabet trials (the simulated
  person, variation human, seed 0, ``--trials`` per letter); the sample is N fresh draws of each
  letter by the same person (seed 1). As N grows this is the Bayes posterior's ranking: what any
  recogniser of these prefixes could reach, knowing the person's variation exactly;
* ``--data D --shots K --copies N``: the queries are the later takes of a dataset (the as-user
  split: the first K of each letter train); the sample is the K takes and N augmented copies of
  each (``cernet_cli.data.augment``, ``--level``): a variation model in place of the person's.

    python bench/prefix_knn.py --sim 200
    python bench/prefix_knn.py --data runs/pbd3/pbdlib.npz --shots 1 --copies 30
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cernet_cli.files import write_json

FRACTIONS = (0.25, 0.5)
KS = (5, 10, 25)


def _builtin_trials(trials: int, draws: int):
    from cernet_cli.data.alphabet import builtin_alphabet
    from cernet_cli.robot.registry import make_backend

    R = builtin_alphabet().trajectories.astype(np.float64)
    sim, y = make_backend("sim"), np.arange(len(R))
    Q = np.asarray(sim.simulate_demonstrations(np.repeat(R, trials, axis=0), "human", seed=0))
    S = np.asarray(sim.simulate_demonstrations(np.repeat(R, draws, axis=0), "human", seed=1))
    return Q, np.repeat(y, trials), S, np.repeat(y, draws)


def _data_trials(path: str, shots: int, copies: int, level: str):
    from recognition_user import split_indices

    from cernet_cli.data.augment import augment
    from cernet_cli.data.dataset import load_dataset

    ds = load_dataset(path)
    tr, te = split_indices(ds.labels, shots)
    classes = sorted(set(ds.labels))
    y = np.array([classes.index(l) for l in ds.labels])
    x = ds.trajectories.astype(np.float64)
    S = np.concatenate([x[tr], augment(x[tr], level, copies, 1)]) if copies else x[tr]
    return x[te], y[te], S, np.concatenate([y[tr]] * (copies + 1))


def knn_scores(Q, qy, S, sy, n: int, ks=KS) -> list[dict]:
    """Top-1 and AUROC of p(top) of the k-NN posterior on the first n steps, for each k."""
    from dtaidistance import dtw_ndim

    from cernet_cli.metrics.calibration import auroc

    series = [np.ascontiguousarray(t[:n]) for t in np.concatenate([Q, S])]
    M = dtw_ndim.distance_matrix_fast(series, block=((0, len(Q)), (len(Q), len(series))), compact=False)
    M = M[: len(Q), len(Q) :]
    order, K, out = np.argsort(M, axis=1), int(sy.max()) + 1, []
    nearest = M[np.arange(len(Q)), order[:, 0]]
    for k in ks:
        P = np.stack([(sy[order[:, :k]] == c).mean(1) for c in range(K)], 1)
        ok = P.argmax(1) == qy
        conf = P.max(1) - 1e-9 * nearest  # ties of the fraction broken by the nearest neighbour
        out.append({"k": k, "top1": float(ok.mean()), "auroc": auroc(conf, ok), "errors": int((~ok).sum())})
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim", type=int, default=200, help="built-in alphabet: draws per letter in the sample")
    ap.add_argument("--trials", type=int, default=10, help="built-in alphabet: query trials per letter")
    ap.add_argument("--data", default=None, help="a dataset instead (takes in the order recorded)")
    ap.add_argument("--shots", type=int, default=1)
    ap.add_argument("--copies", type=int, default=30, help="--data: augmented copies of each training take")
    ap.add_argument("--level", default="human", help="--data: the augmentation level")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    if a.data:
        Q, qy, S, sy = _data_trials(a.data, a.shots, a.copies, a.level)
        what = f"{a.data}, {a.shots} takes + {a.copies} copies ({a.level}) a letter"
    else:
        Q, qy, S, sy = _builtin_trials(a.trials, a.sim)
        what = f"built-in alphabet, sim person: {a.sim} draws a letter"
    out: dict = {"sample": what, "queries": len(Q), "by_fraction": []}
    for f in FRACTIONS:
        rows = knn_scores(Q, qy, S, sy, max(2, int(round(f * Q.shape[1]))))
        out["by_fraction"].append({"fraction": f, "knn": rows})
        print(
            f"{what}, {len(Q)} queries, {f:.0%} observed: "
            + "  ".join(f"k {r['k']}: Top-1 {r['top1']:.3f} AUROC {r['auroc']:.3f}" for r in rows)
        )
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    write_json(a.json, out)
    return out


if __name__ == "__main__":
    main()
