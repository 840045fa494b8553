"""Recognition benchmark: CERNet (synthesis; optionally the paper's past reconstruction) against
its peers on the same trials, per protocol, with calibration, early decisions and live step time.

Peers (``--peers``, default ``dtw,gru``): DTW-1NN (prefix and open-end), a discriminative GRU
trained on prefixes of the same training demos (``baselines/gru.py``, the upper bound), and
aeon's TEASER (``baselines/early.py``; ``teaser``, needs ``pip install 'cernet[peers]'``).

Protocols (``--protocols``, comma-separated):

* ``sim-human``, ``sim-high``: a model trained on the paper's letters; the simulator's person
  writes each letter ``--trials`` times at that variation (seed ``--seed``);
* ``pbd1``, ``pbd3``, ``pbd5``: PbDlib 2Dletters, the first k demos of every letter trained,
  every other demo recognised.

Per protocol: Top-1/Top-2 at 25/50/75/100 % observed for CERNet and each peer (DTW-1NN prefix and
open-end, nearest over every training demo; GRU; TEASER); AUROC / ECE (15 bins) / Brier / AURC / selective
accuracy at 50 % coverage of p(class | prefix); early decisions at p >= 0.8 / 0.9 / 0.95 (accuracy,
earliness, harmonic mean); live step time of one trial (``SynthesisRecogniser``).  Figures per
protocol in ``--figures``: accuracy vs fraction observed (CERNet every step, every peer's
points), risk-coverage at each fraction, reliability diagram at 100 %.

    python bench/recognition.py --protocols sim-human,pbd1,pbd3 --preset F --epochs 1500 \\
        --models runs/recognition --json bench/results/recognition.json --figures bench/results/recognition
    python bench/recognition.py --protocols pbd3 --model pbd3=runs/pbd3_F ...    # reuse a trained model

``--as-user`` runs the user's path instead: ``cernet train --data D --out R`` and ``cernet infer
--model R --from Q`` as subprocesses with the defaults (``bench/recognition_user.py``; protocols
builtin, recorded, lerobot, pbd1/3/5; ``--train-args`` for a shorter run, said in the table):

    python bench/recognition.py --as-user --protocols builtin,recorded,lerobot,pbd3 --json bench/results/recognition_user.json

and ten real people's $1 gestures, one person at a time (``dollar-person:k=3:s02``, ``dollar-sitting:s05``,
``dollar-across:s05``, ``dollar-stranger:k=1:s05``; bench/recognition_user.py)::

    python bench/recognition.py --as-user --protocols dollar-person:k=3:s02,dollar-person:k=3:s03 \\
        --json bench/results/recognition_people.json --md bench/results/recognition_people.md

A model not given with ``--model NAME=DIR`` is trained here (``--preset``, ``--epochs``,
``--augment``) into ``--models/NAME`` (and reused from there on the next run).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import PAPER_DATA, SHARED  # noqa: E402

from cernet_cli.files import write_json  # noqa: E402
from cernet_cli.run_layout import CHECKPOINT_GLOB  # noqa: E402

PBD = SHARED / "data" / "pbdlib_2Dletters"
FRACTIONS = (0.25, 0.5, 0.75, 1.0)
THRESHOLDS = (0.8, 0.9, 0.95)
AS_USER_TRIALS = 40  # --as-user queries per letter (sim person, recordings): enough that the ECE goal can be told from noise


def protocol_data(name: str, trials: int, seed: int):
    """(training Dataset, test trajectories (B, T, 3) m, test labels, description); sim trials
    are made once the model is known (they follow its training letters)."""
    from cernet_cli.data.dataset import Dataset, import_raw_npy

    if name.startswith("sim-"):
        return import_raw_npy(PAPER_DATA), None, None, f"sim, {name[4:]} variation, {trials} per letter"
    if name.startswith("pbd"):
        from cernet_cli.data.pbdlib import import_pbdlib

        k = int(name[3:])
        ds = import_pbdlib(PBD)
        seen: dict[str, int] = {}
        tr, te = [], []
        for i, l in enumerate(ds.labels):
            seen[l] = seen.get(l, 0) + 1
            (tr if seen[l] <= k else te).append(i)
        train = Dataset(ds.trajectories[tr], [ds.labels[i] for i in tr], ds.dt, dict(ds.metadata))
        return train, ds.trajectories[te].astype(np.float64), [ds.labels[i] for i in te], f"PbDlib {k}-shot"
    raise SystemExit(f"unknown protocol {name!r}")


def model_for(name: str, train, a) -> tuple[object, dict]:
    from cernet_cli.data.dataset import save_dataset
    from cernet_cli.model.memory import load_model
    from cernet_cli.training.loop import train as train_api

    given = dict(m.split("=", 1) for m in a.model) if a.model else {}
    key = "sim" if name.startswith("sim-") else name
    if key in given:
        return load_model(given[key]), {"model": given[key]}
    out = Path(a.models) / f"{key}_{a.preset}_{a.epochs}" + (f"_aug-{a.augment}" if a.augment else "")
    if not any(out.glob(CHECKPOINT_GLOB)):
        out.mkdir(parents=True, exist_ok=True)
        src = save_dataset(train, out / "train.npz")  # the model's data source: calibration, DTW templates
        train.metadata["source"] = str(src)
        t0 = time.perf_counter()
        r = train_api(train, a.preset, epochs=a.epochs, out=out, augment=a.augment, threads=1)
        print(
            f"[{name}] trained {a.preset} {a.epochs} epochs on {len(train)} demos: min loss {r.min_loss[0]:.2e} "
            f"({time.perf_counter() - t0:.0f} s)",
            flush=True,
        )
    return load_model(out), {"model": str(out), "preset": a.preset, "epochs": a.epochs, "augment": a.augment}


def live_step_ms(mem, cfg, cal, trial) -> dict:
    from cernet_cli.inference.recognisers import SynthesisRecogniser

    t0 = time.perf_counter()
    rec = SynthesisRecogniser(mem, cfg, len(trial), cal)
    build = (time.perf_counter() - t0) * 1e3
    ms = []
    for x in trial:
        ts = time.perf_counter()
        rec.observe(x)
        ms.append((time.perf_counter() - ts) * 1e3)
    ms = np.array(ms)
    return {
        "build_ms": build,
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "hypotheses": int(len(rec.hyp.C)),
        "retimings": int(rec.hyp.bank.shape[0]),
    }


def figures(out: Path, name: str, p_hist, truth, dtw_rows, past_hist=None) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cernet_cli.metrics.calibration import reliability, risk_coverage, top_confidence

    out.mkdir(parents=True, exist_ok=True)
    T = p_hist.shape[1]
    f = np.arange(1, T + 1) / T
    paths = []

    def at(fr):  # (confidence, correct) after fraction fr observed
        return top_confidence(p_hist[:, max(1, int(round(fr * T))) - 1], truth)

    def save(fig, ax, what: str, xlabel: str, ylabel: str, title: str) -> None:
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out / f"{name}_{what}.png")
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.plot(f, (p_hist.argmax(-1) == truth[:, None]).mean(0), label="CERNet synthesis Top-1")
    if past_hist is not None:
        ax.plot(f, (past_hist.argmax(-1) == truth[:, None]).mean(0), label="CERNet past reconstruction Top-1")
    for mode, rows in dtw_rows.items():
        ax.plot([r["fraction"] for r in rows], [r["top1"] for r in rows], "o--", label=mode)
    ax.set_ylim(0, 1.02)
    save(fig, ax, "accuracy", "fraction of the trajectory observed", "accuracy", name)
    fig, ax = plt.subplots(figsize=(4.5, 3.8))
    for fr in FRACTIONS:
        ax.plot(*risk_coverage(*at(fr)), label=f"{fr:.0%} observed")
    save(fig, ax, "risk_coverage", "coverage", "risk (error rate)", f"{name}: risk-coverage")
    fig, ax = plt.subplots(figsize=(4.5, 3.8))
    for fr in (0.5, 1.0):
        rows = [b for b in reliability(*at(fr))["bins"] if b["n"]]
        ax.plot([b["confidence"] for b in rows], [b["accuracy"] for b in rows], "o-", label=f"{fr:.0%} observed")
    ax.plot([0, 1], [0, 1], "k:", lw=1)
    save(fig, ax, "reliability", "confidence (top p)", "accuracy", f"{name}: reliability (15 bins)")
    return [str(p) for p in paths]


PEER_NAMES = {
    "dtw_nn_prefix": "DTW-1NN prefix",
    "dtw_nn_open_end": "DTW-1NN open-end",
    "gru": "GRU (discriminative)",
    "teaser": "TEASER (aeon)",
}


def learned_peers(peers: set, x, lab, obs, labels, a) -> dict:
    """The learned peers (``--peers gru,teaser``), trained on the model's training demos, Top-1
    at each fraction on the same trials; TEASER is left out (with a note) without aeon."""
    out = {}
    if "gru" in peers:
        from cernet_cli.baselines.gru import classify_prefixes, fit_gru

        m = fit_gru(x, lab, seed=a.seed, epochs=a.gru_epochs)
        out["gru"] = [{k: v for k, v in r.items() if k != "pred"} for r in classify_prefixes(m, obs, FRACTIONS, labels)]
        out["gru_train"] = {"train_s": m.train_s, "final_loss": m.final_loss, "epochs": a.gru_epochs, "seed": a.seed}
    if "teaser" in peers:
        from cernet_cli.baselines import early

        if not early.available():
            out["teaser_skipped"] = "aeon is not installed (pip install 'cernet[peers]')"
            print(f"  TEASER left out: {out['teaser_skipped']}", flush=True)
        else:
            t0 = time.perf_counter()
            m = early.fit_teaser(x, lab, seed=a.seed)
            out["teaser"] = [
                {k: v for k, v in r.items() if k != "pred"} for r in early.classify_prefixes(m, obs, FRACTIONS, labels)
            ]
            out["teaser_train_s"] = time.perf_counter() - t0
    return out


def run_protocol(name: str, a) -> dict:
    from cernet_cli.baselines.dtw_nn import evaluate as dtw_eval
    from cernet_cli.experiments.recognise import simulated_trials
    from cernet_cli.inference.calibration import calibration_for
    from cernet_cli.inference.config import InferConfig
    from cernet_cli.inference.recognisers import synthesis_batch
    from cernet_cli.metrics.calibration import by_fraction, early_decisions
    from cernet_cli.metrics.recognition import accuracy_vs_fraction
    from cernet_cli.robot.registry import make_backend

    train, obs, labels, desc = protocol_data(name, a.trials, a.seed)
    mem, info = model_for(name, train, a)
    if obs is None:  # the simulated person writes the training letters
        ref = train.first_per_class()
        labels = [c for c in mem.classes for _ in range(a.trials)]
        obs = simulated_trials(mem, ref, labels, make_backend("sim"), name[4:], seed=a.seed).observed
    truth = np.array(mem.class_ids(labels))
    cfg = InferConfig(
        method="synthesis",
        hypotheses=a.hypotheses,
        velocity_weight=a.velocity_weight,
        offset_prior=None if a.offset_prior < 0 or a.cost == "dtw" else a.offset_prior,
        cost=a.cost,
        band=a.band,
    )
    t0 = time.perf_counter()
    cal = calibration_for(mem, cfg, train)
    cal_s = time.perf_counter() - t0
    res = synthesis_batch(mem, obs, cfg, cal)
    p = res.C_history
    row = {
        "protocol": desc,
        "trials": len(labels),
        "train_demos": len(train),
        **info,
        "calibration_fit_s": cal_s,
        "temperature": res.temperature,
        "hypotheses": res.hypotheses,
        "config": cfg.to_dict(),
        "wall_s": res.wall_s,
        "cernet": accuracy_vs_fraction(p, truth, FRACTIONS),
        "calibration": by_fraction(p, truth, FRACTIONS),
        "early": [{k: v for k, v in early_decisions(p, truth, P).items() if k not in ("step", "pred")} for P in THRESHOLDS],
    }
    x, lab = train.trajectories.astype(np.float64), list(train.labels)
    peers = set(a.peers.split(",")) if a.peers else set()
    if "dtw" in peers:
        row["dtw_nn_prefix"] = dtw_eval(obs, np.array(labels), x, lab, FRACTIONS, "prefix")
        row["dtw_nn_open_end"] = dtw_eval(obs, np.array(labels), x, lab, FRACTIONS, "open_end")
    row.update(learned_peers(peers, x, lab, obs, labels, a))
    past_hist = None
    if a.past:
        from cernet_cli.inference.reconstruction import infer_batch

        pres = infer_batch(mem, obs, InferConfig(method="past", every=a.past_every))
        past_hist = pres.C_history
        row["cernet_past"] = accuracy_vs_fraction(past_hist, truth, FRACTIONS)
        row["cernet_past_wall_s"] = pres.wall_s
    row["live"] = live_step_ms(mem, cfg, cal, obs[0])
    if a.figures:
        curves = {PEER_NAMES[k]: row[k] for k in PEER_NAMES if k in row}
        row["figures"] = figures(Path(a.figures), name, p, truth, curves, past_hist)
    return row


def fmt(rows, key="top1") -> str:
    return " ".join(f"{r[key]:.3f}" for r in rows)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--protocols", default="sim-human,pbd1,pbd3")
    ap.add_argument("--model", action="append", default=[], help="NAME=DIR (NAME: sim, pbd1, pbd3, pbd5)")
    ap.add_argument("--models", default="runs/recognition", help="where models trained here go")
    ap.add_argument("--preset", default="F")
    ap.add_argument("--epochs", type=int, default=1500)
    ap.add_argument("--augment", default=None, help="train with cernet train --augment LEVEL")
    ap.add_argument(
        "--trials",
        type=int,
        default=None,
        help=f"sim: trials per letter (default 10; --as-user {AS_USER_TRIALS}: 1,040 queries, on which calibrated "
        "confidences score an ECE of ~0.03 at 25 %%, under the goal's 0.05; on 260, ~0.07)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hypotheses", default="auto")
    ap.add_argument("--velocity-weight", type=float, default=None, help="default: fitted with the temperature (calibration)")
    ap.add_argument("--offset-prior", type=float, default=30.0, help="translation prior weight (steps); < 0: none")
    ap.add_argument("--cost", default="grid", help="grid (re-timing grid) | dtw (DTW of the prefix, no translation)")
    ap.add_argument("--band", type=int, default=0, help="dtw: Sakoe-Chiba band (steps, 0: none)")
    ap.add_argument("--past", action="store_true", help="also run the paper's past reconstruction (slow)")
    ap.add_argument("--past-every", type=int, default=1)
    ap.add_argument(
        "--peers",
        default="dtw,gru",
        help="comma-separated: dtw (DTW-1NN prefix and open-end), "
        "gru (discriminative GRU on prefixes), teaser (aeon's TEASER; needs cernet[peers])",
    )
    ap.add_argument("--gru-epochs", type=int, default=300)
    ap.add_argument("--json", default=None)
    ap.add_argument("--figures", default=None)
    ap.add_argument(
        "--as-user",
        action="store_true",
        help="run `cernet train` + `cernet infer` as subprocesses with the defaults (bench/recognition_user.py)",
    )
    ap.add_argument("--train-args", default="", help="--as-user: extra `cernet train` options (not the defaults)")
    ap.add_argument("--infer-args", default="", help="--as-user: extra `cernet infer` options (not the defaults)")
    ap.add_argument("--letters", default=None, help="--as-user: only these letters (recorded, lerobot, pbd*)")
    ap.add_argument("--md", default=None, help="--as-user dollar-*: the per-person table (markdown) here")
    ap.add_argument("--repeats", type=int, default=3, help="--as-user recorded/lerobot: takes per letter trained")
    ap.add_argument(
        "--query-repeats",
        type=int,
        default=AS_USER_TRIALS,
        help="--as-user recorded/lerobot: takes recognised per letter (10 letters x 40: calibrated confidences "
        "score an ECE of ~0.05 at 25 %%; x 10, ~0.1)",
    )
    a = ap.parse_args()
    if a.trials is None:
        a.trials = AS_USER_TRIALS if a.as_user else 10
    torch.set_num_threads(1)
    if a.as_user:
        import recognition_user

        return recognition_user.main(a)
    out = {"fractions": list(FRACTIONS), "protocols": {}}
    for name in a.protocols.split(","):
        row = run_protocol(name, a)
        out["protocols"][name] = row
        cal = row["calibration"][-1]
        e = {r["threshold"]: r for r in row["early"]}[0.9]
        print(f"[{name}] {row['protocol']}, {row['trials']} trials, {row['hypotheses']}")
        print(f"  {'CERNet synthesis Top-1':<28}{fmt(row['cernet'])}   ({row['wall_s']:.1f} s, T {row['temperature']:.3g})")
        if "cernet_past" in row:
            print(f"  CERNet past recon Top-1 {fmt(row['cernet_past'])}   ({row['cernet_past_wall_s']:.0f} s)")
        for k, label in PEER_NAMES.items():
            if k in row:
                print(f"  {label + ' Top-1':<28}{fmt(row[k])}")
        auc = "n/a" if cal["auroc"] is None else f"{cal['auroc']:.3f}"
        print(
            f"  at 100 %: AUROC {auc}  ECE {cal['ece']:.3f}  Brier {cal['brier']:.3f}  AURC {cal['aurc']:.4f}  "
            f"sel.acc@50% {cal['selective_accuracy_50']:.3f};  commit p>=0.9: acc {e['accuracy']:.3f} "
            f"earliness {e['earliness']:.2f} HM {e['harmonic_mean']:.3f}"
        )
        lv = row["live"]
        print(f"  live step p50 {lv['p50_ms']:.2f} ms p99 {lv['p99_ms']:.2f} ms (build {lv['build_ms']:.0f} ms)", flush=True)
        write_json(a.json, out)


if __name__ == "__main__":
    main()
