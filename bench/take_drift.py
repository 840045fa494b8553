"""`python bench/take_drift.py DATA`: do a person's takes drift, and does it reach the calibration?

Recognition's temperature is fitted on the training takes, each scored against the other takes
of its class (``inference.calibration.calibrate``). That is right if a new take lies as far from the
stored takes as a training take lies from its siblings. This bench measures it on the data alone
(no network), by DTW (dtaidistance, positions in metres) on the first 25 % and on 100 % of each take:

* **drift**: the DTW between two takes of a letter against how far apart they are in the file's
  order (1 = recorded one after the other), each over its letter's median: a rising row means
  takes recorded together are more alike than takes recorded apart;
* **gap**: with the first ``--shots`` takes of each letter as the training takes (the split of
  ``bench/recognition.py --as-user``), the median DTW of a training take to its nearest other
  training take of its letter (what calibration sees) against that of a later take to its
  nearest training take (what recognition meets), and the same with two training takes as
  candidates for both (``--shots`` 3: the same number of candidates);
* **timing**: where two training takes of a letter are in step with each other: on the DTW
  warping path between them, the steps j of one matched with step n of the other, |j - n|
  (median over pairs, and its 90th percentile), at 25 and 50 % of a take: what `cernet infer
  --end-window` would have to absorb (docs/inference.md "Where the prefix ends").

    python bench/take_drift.py runs/pbd3/pbdlib.npz --shots 3 --json drift.json --figure docs/take_drift.png
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from cernet_cli.files import write_json

FRACTIONS = (0.25, 1.0)
TIMING_FRACTIONS = (0.25, 0.5)  # the end of the prefix is aligned at 100 %


def _dtw(a: np.ndarray, b: np.ndarray) -> float:
    from dtaidistance import dtw_ndim

    return float(dtw_ndim.distance(np.ascontiguousarray(a), np.ascontiguousarray(b)))


def drift(x: np.ndarray, labels: np.ndarray, n: int) -> dict[int, float]:
    """{separation in the file's order: median over pairs of DTW / the letter's median DTW}."""
    by: dict[int, list[float]] = defaultdict(list)
    for c in sorted(set(labels)):
        idx = np.flatnonzero(labels == c)
        D = np.array([[_dtw(x[i, :n], x[j, :n]) for j in idx] for i in idx])
        med = np.median(D[np.triu_indices(len(idx), 1)])
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                by[b - a].append(D[a, b] / med)
    return {k: float(np.median(v)) for k, v in sorted(by.items())}


def gap(x: np.ndarray, labels: np.ndarray, shots: int, n: int) -> dict | None:
    """The calibration's view (a training take to its nearest sibling) against a new take's (None:
    no letter has a take after its first ``shots``, as in a training file alone)."""
    from recognition_user import split_indices

    tr, te = split_indices(list(labels), shots)
    if not te:
        return None
    sib = [min(_dtw(x[i, :n], x[j, :n]) for j in tr if j != i and labels[j] == labels[i]) for i in tr]
    new = [min(_dtw(x[i, :n], x[j, :n]) for j in tr if labels[j] == labels[i]) for i in te]
    # the same number of candidates as a sibling has: the later training takes of the letter only
    new_k = [min(_dtw(x[i, :n], x[j, :n]) for j in [k for k in tr if labels[k] == labels[i]][1:]) for i in te]
    return {
        "sibling": float(np.median(sib)),
        "new": float(np.median(new)),
        "new_same_candidates": float(np.median(new_k)),
        "ratio": float(np.median(new) / np.median(sib)),
        "n_train": len(tr),
        "n_new": len(te),
    }


def timing(x: np.ndarray, labels: np.ndarray, shots: int, fraction: float) -> dict | None:
    """How far two training takes of a letter are out of step (metrics.dtw.takes_out_of_step)."""
    from recognition_user import split_indices

    from cernet_cli.metrics.dtw import takes_out_of_step

    tr, _ = split_indices(list(labels), shots)
    return takes_out_of_step(x[tr], labels[tr], fraction)


def figure(out: dict, path: str) -> None:
    """The drift rows as lines: DTW over the letter's median against the separation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for row in out["by_fraction"]:
        k = sorted(row["drift"])
        g = row["gap"]
        label = f"first {row['fraction']:.0%} of each take" + (
            f" ({out['shots']} trained: a later take x{g['ratio']:.2f} farther)" if g else ""
        )
        ax.plot(k, [row["drift"][i] for i in k], "o-", label=label)
    ax.axhline(1.0, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("how far apart the two takes are in the order recorded (1 = one after the other)")
    ax.set_ylabel("DTW between them / the letter's median")
    ax.set_title(f"A person's takes drift ({out['data'].split('/')[-1]}, {out['letters']} letters)", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="a cernet dataset (.npz), takes of a letter in the order recorded")
    ap.add_argument("--shots", type=int, default=3, help="training takes per letter (the first ones), >= 2")
    ap.add_argument("--json", default=None)
    ap.add_argument("--figure", default=None, help="a PNG of the drift rows")
    a = ap.parse_args(argv)
    if a.shots < 2:
        raise SystemExit("--shots must be >= 2: a training take needs a sibling")
    from cernet_cli.data.dataset import load_dataset

    ds = load_dataset(a.data)
    x, labels = ds.trajectories.astype(np.float64), np.array(ds.labels)
    out: dict = {"data": a.data, "shots": a.shots, "letters": len(set(labels)), "by_fraction": []}
    for f in FRACTIONS:
        n = max(2, int(round(f * x.shape[1])))
        d, g = drift(x, labels, n), gap(x, labels, a.shots, n)
        out["by_fraction"].append({"fraction": f, "drift": d, "gap": g})
        print(f"{f:.0%} observed: DTW / the letter's median, by separation: " + " ".join(f"{k}:{v:.2f}" for k, v in d.items()))
        if g is None:
            print(f"   no letter has a take after its first {a.shots}: no gap to measure (it needs later takes)")
        else:
            print(
                f"   a training take to its nearest sibling {g['sibling']:.4f}; a later take to its nearest training take "
                f"{g['new']:.4f} (x{g['ratio']:.2f}; with the same {a.shots - 1} candidates {g['new_same_candidates']:.4f})"
            )
    out["timing"] = [timing(x, labels, a.shots, f) for f in TIMING_FRACTIONS]  # --shots >= 2: pairs exist
    for f, t in zip(TIMING_FRACTIONS, out["timing"]):
        print(
            f"timing at {f:.0%} (step {t['step']}): two training takes of a letter matched {t['median']:.1f} steps "
            f"apart (median; p90 {t['p90']:.1f}), {t['median_of_n']:.2f} of the steps observed"
        )
    write_json(a.json, out)
    if a.figure:
        figure(out, a.figure)
    return out


if __name__ == "__main__":
    main()
