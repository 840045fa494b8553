"""`python bench/recognition.py --as-user`: the user's path is the bench's path (issue 23 item 2).

Per protocol, exactly what a user types, as subprocesses, with the defaults:

    cernet train --data D --out R                 (+ --train-args, said in the table when given)
    cernet infer --model R --from Q --json J      (or --letter-trials N for the simulated person;
                                                   + --infer-args, said in the table when given)

and the table is read from J: Top-1 at 25/50/75/100 % observed, ECE (and the ECE perfectly
calibrated confidences would score on those queries, with the chance of the observed one from them:
``metrics.calibration.ece_consistency``) and AUROC of p(class) at each
fraction, whether the recognition was calibrated, and DTW-1NN (prefix, every training demo) on
the same queries (infer's own peer).  Protocols:

* ``builtin``: ``--data builtin``, the simulated person ``--letter-trials N``;
* ``recorded``: ``cernet record --backend sim --repeats K`` (seed 0) trained, a second recording
  (seed 1) recognised;
* ``lerobot``: those two recordings through ``cernet data export --format lerobot`` and
  ``cernet data import``;
* ``pbd1``/``pbd3``/``pbd5``: ``cernet data import`` of PbDlib 2Dletters, the first k demos of
  each letter trained, every other demo recognised (as ``protocol_data`` in recognition.py).
"""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

from cernet_cli.run_layout import CHECKPOINT_GLOB, RECOGNITION_SUFFIX, SEED_PREFIX

FRACTIONS = (0.25, 0.5, 0.75, 1.0)


def cernet(*args, log=None) -> float:
    """Run one cernet command as a user would (a subprocess); returns its wall time."""
    exe = shutil.which("cernet")
    cmd = [exe] if exe else [sys.executable, "-c", "from cernet_cli.cli import main; main()"]
    cmd += [str(a) for a in args]
    print("  $ " + " ".join(shlex.quote(c) for c in ["cernet"] + cmd[1:]), flush=True)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if log is not None:
        log.write(f"$ cernet {' '.join(shlex.quote(c) for c in cmd[1:])}\n{r.stdout}{r.stderr}\n")
        log.flush()
    if r.returncode != 0:
        raise SystemExit(f"cernet {args[0]} failed ({r.returncode}): {r.stderr.strip()[-500:]}")
    return time.perf_counter() - t0


def split_indices(labels, k: int) -> tuple[list[int], list[int]]:
    """The as-user split: (the first k takes of each label in the file's order, the rest)."""
    seen: dict[str, int] = {}
    tr: list[int] = []
    te: list[int] = []
    for i, l in enumerate(labels):
        seen[l] = seen.get(l, 0) + 1
        (tr if seen[l] <= k else te).append(i)
    return tr, te


def _split(all_npz: Path, k: int, train: Path, query: Path) -> None:
    from cernet_cli.data.dataset import Dataset, load_dataset, save_dataset

    ds = load_dataset(all_npz)
    tr, te = split_indices(ds.labels, k)
    for idx, path in ((tr, train), (te, query)):
        save_dataset(Dataset(ds.trajectories[idx], [ds.labels[i] for i in idx], ds.dt, dict(ds.metadata)), path)


def prepare(name: str, work: Path, a, log) -> tuple[str, list[str], str]:
    """(training data D, the infer arguments that give the queries, a description)."""
    from harness import SHARED

    work.mkdir(parents=True, exist_ok=True)
    letters = ["--letters", a.letters] if a.letters else []
    if name == "builtin":
        return "builtin", ["--letter-trials", str(a.trials)] + letters, f"built-in alphabet, sim person x{a.trials}"
    if name in ("recorded", "lerobot"):
        rec = {}
        for part, seed in (("train", 0), ("query", 1)):
            f = work.parent / f"recorded_{part}" / "demonstrations.npz"
            if part == "query" or not f.exists():  # record resumes a file: more --query-repeats add takes
                cernet(
                    "record",
                    "--backend",
                    "sim",
                    "--letters",
                    a.letters or "abcdefghij",
                    "--repeats",
                    a.repeats if part == "train" else a.query_repeats,
                    "--countdown",
                    0,
                    "-o",
                    f"seed={seed}",
                    "--out",
                    f.parent,
                    log=log,
                )
            rec[part] = f
        if name == "recorded":
            return str(rec["train"]), ["--from", str(rec["query"])], f"cernet record --backend sim, {a.repeats} takes"
        out = {}
        for part, f in rec.items():
            lr, npz = work / f"lerobot_{part}", work / f"{part}.npz"
            if part == "query" or not npz.exists():  # the recorded queries may have grown (above)
                shutil.rmtree(lr, ignore_errors=True)
                cernet("data", "export", f, "--format", "lerobot", "--out", lr, log=log)
                cernet("data", "import", lr, "--out", npz, log=log)
            out[part] = npz
        return str(out["train"]), ["--from", str(out["query"])], "LeRobot export + import of the recordings"
    if name.startswith("pbd"):
        k = int(name[3:])
        all_npz, train, query = work / "pbdlib.npz", work / "train.npz", work / "query.npz"
        if not all_npz.exists():
            cernet("data", "import", SHARED / "data" / "pbdlib_2Dletters", *letters, "--out", all_npz, log=log)
        _split(all_npz, k, train, query)
        return str(train), ["--from", str(query)], f"PbDlib {k}-shot" + (f", letters {a.letters}" if a.letters else "")
    raise SystemExit(f"unknown protocol {name!r}")


def run(name: str, a, log) -> dict:
    work = Path(a.models) / "as_user" / name
    data, queries, desc = prepare(name, work, a, log)
    model, js = work / "model", work / "infer.json"
    extra = shlex.split(a.train_args or "")
    if not any(model.glob(CHECKPOINT_GLOB)):
        shutil.rmtree(model, ignore_errors=True)
        train_s = cernet("train", "--data", data, "--out", model, *extra, log=log)
    else:
        train_s = None
    for p in model.glob(SEED_PREFIX + "*" + RECOGNITION_SUFFIX):  # calibrated by infer itself, as for a user
        p.unlink()
    infer_extra = shlex.split(a.infer_args or "")
    infer_s = cernet("infer", "--model", model, *queries, *infer_extra, "--json", js, log=log)
    s = json.loads(js.read_text())
    cal = {r["fraction"]: r for r in s["calibration"]}
    return {
        "protocol": desc,
        "data": data,
        "train": ["cernet", "train", "--data", data, "--out", str(model), *extra],
        "infer": ["cernet", "infer", "--model", str(model), *queries, *infer_extra],
        "defaults": not extra and not infer_extra,
        "given": {"train": extra, "infer": infer_extra},  # the options beside the defaults
        "train_s": train_s,
        "infer_s": infer_s,
        "trials": s["trials"],
        "calibrated": s.get("calibrated"),
        "uncalibrated_reason": s.get("uncalibrated_reason"),
        "temperature": s.get("temperature"),
        "hypotheses": s.get("hypotheses"),
        "top1": [_at(s["accuracy_vs_fraction"], f) for f in FRACTIONS],
        "ece": [cal[f]["ece"] for f in FRACTIONS],
        "ece_floor": [cal[f]["ece_floor"] for f in FRACTIONS],  # a calibrated predictor's ECE here
        "ece_p": [cal[f]["ece_p"] for f in FRACTIONS],
        "auroc": [cal[f]["auroc"] for f in FRACTIONS],
        "dtw_nn": [r["top1"] for r in s.get("dtw_nn") or []],
    }


def _at(rows, f):
    return min(rows, key=lambda r: abs(r["fraction"] - f))["top1"]


def table(rows: dict) -> str:
    def f(v):
        return "n/a" if v is None else f"{v:.2f}"

    out = [
        "| protocol | settings | calibrated | Top-1 25/50/75/100 % | DTW-1NN 25/50/75/100 % | ECE 25/50/75/100 % "
        "| ECE if calibrated (p) | AUROC 25/50/75/100 % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        settings = "defaults" if r["defaults"] else "; ".join(f"{c} " + " ".join(v) for c, v in r["given"].items() if v)
        out.append(
            f"| {name}: {r['protocol']} ({r['trials']} queries) | {settings} | "
            f"{'yes, T ' + format(r['temperature'], '.3g') if r['calibrated'] else 'NO'} | "
            + " / ".join(f(v) for v in r["top1"])
            + " | "
            + " / ".join(f(v) for v in r["dtw_nn"])
            + " | "
            + " / ".join(f(v) for v in r["ece"])
            + " | "
            + " / ".join(f"{f(v)} ({f(q)})" for v, q in zip(r["ece_floor"], r["ece_p"]))
            + " | "
            + " / ".join(f(v) for v in r["auroc"])
            + " |"
        )
    return "\n".join(out)


def main(a) -> None:
    from cernet_cli.files import write_json

    out = {
        "mode": "as-user",
        "fractions": list(FRACTIONS),
        "train_args": a.train_args,
        "infer_args": a.infer_args,
        "protocols": {},
    }
    Path(a.models).mkdir(parents=True, exist_ok=True)
    with open(Path(a.models) / "as_user.log", "a") as log:
        for name in a.protocols.split(","):
            print(f"[{name}]", flush=True)
            out["protocols"][name] = row = run(name, a, log)
            print(
                f"  Top-1 {' '.join(f'{v:.3f}' for v in row['top1'])}   DTW-1NN "
                f"{' '.join(f'{v:.3f}' for v in row['dtw_nn'])}   ECE {' '.join(f'{v:.3f}' for v in row['ece'])}"
                f"   AUROC {' '.join('n/a' if v is None else f'{v:.3f}' for v in row['auroc'])}   calibrated "
                f"{row['calibrated']} (T {row['temperature']})",
                flush=True,
            )
            write_json(a.json, out)
    print(table(out["protocols"]))
