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
  each letter trained, every other demo recognised (as ``protocol_data`` in recognition.py);
* the $1 unistroke logs of ten people (``../shared/data/dollar_unistroke``, s02-s11), each set made
  by ``cernet data import xml_logs --subject S --speed V --takes N`` (``dollar_selections``):

  - ``dollar-person:k=K:sNN``: K medium takes of each gesture of sNN train (K = 1, 3, 5), that
    person's 20 slow and fast takes of each gesture are the queries (320);
  - ``dollar-sitting:sNN``: sNN's medium and slow takes 1-3 train (two sittings: the calibration
    leaves one sitting out), sNN's fast takes are the queries (160);
  - ``dollar-across:sNN``: 3 medium takes of each gesture from each of the other nine people
    train (432), sNN's 30 takes of each gesture are the queries (480);
  - ``dollar-stranger:k=K:sNN``: K medium takes of each gesture from sNN alone train (K = 1, 3),
    every take of the other nine people is a query (4,320).

  Each person's row stays in ``--models/as_user/<protocol>/row.json`` (a rerun reads it back and
  runs nothing); ``--md`` writes the table per protocol and person, with the mean over people and
  the worst person, from the rows finished so far.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

from cernet_cli.run_layout import CHECKPOINT_GLOB, RECOGNITION_SUFFIX, SEED_PREFIX

FRACTIONS = (0.25, 0.5, 0.75, 1.0)
PEOPLE = tuple(f"s{i:02d}" for i in range(2, 12))  # the $1 study's ten people (s01: the authors' pilot)
DOLLAR_KINDS = {"person": (1, 3, 5), "sitting": None, "across": None, "stranger": (1, 3)}  # kind: the k allowed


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


def parse_dollar(name: str) -> tuple[str, int | None, str]:
    """``"dollar-person:k=3:s05"`` -> ("person", 3, "s05"); ``"dollar-sitting:s05"`` -> ("sitting",
    None, "s05").  A name that is none of the four protocols is refused with one line."""
    m = re.fullmatch(r"dollar-(\w+)(?::k=(\d+))?:(s\d\d)", name.strip())
    kind, k, person = (m.group(1), m.group(2) and int(m.group(2)), m.group(3)) if m else (None, None, None)
    ks = DOLLAR_KINDS.get(kind, ())
    if not m or kind not in DOLLAR_KINDS or person not in PEOPLE or (k is None) != (ks is None) or (ks and k not in ks):
        raise SystemExit(
            f"protocol {name!r}: give dollar-person:k=1|3|5:sNN, dollar-sitting:sNN, dollar-across:sNN or "
            f"dollar-stranger:k=1|3:sNN, sNN one of {PEOPLE[0]}-{PEOPLE[-1]}"
        )
    return kind, k, person


def dollar_selections(kind: str, k: int | None, person: str, people=PEOPLE) -> tuple[dict, dict]:
    """(the training takes, the queries) of a $1 protocol, each as ``cernet data import``'s
    selection: {"subject": "s02,s03", "speed": "medium", "takes": "1-3"} (a key left out: every
    value).  Protocols: the module docstring."""
    others = ",".join(p for p in people if p != person)
    if kind == "person":
        return {"subject": person, "speed": "medium", "takes": _first(k)}, {"subject": person, "speed": "slow,fast"}
    if kind == "sitting":
        return {"subject": person, "speed": "medium,slow", "takes": "1-3"}, {"subject": person, "speed": "fast"}
    if kind == "across":
        return {"subject": others, "speed": "medium", "takes": "1-3"}, {"subject": person}
    if kind == "stranger":
        return {"subject": person, "speed": "medium", "takes": _first(k)}, {"subject": others}
    raise ValueError(f"unknown $1 protocol {kind!r}")


def _first(k: int) -> str:
    """Take numbers 1..k as ``--takes`` writes them."""
    return "1" if k == 1 else f"1-{k}"


def selected(takes: list[dict], selection: dict) -> list[int]:
    """Indices of the take records (``Dataset.takes``: subject, speed, take) that a selection of
    ``dollar_selections`` picks, as ``cernet data import`` picks them."""
    from cernet_cli.data.dollar import parse_takes

    subjects = set(selection["subject"].split(",")) if selection.get("subject") else None
    speeds = set(selection["speed"].split(",")) if selection.get("speed") else None
    numbers = parse_takes(selection.get("takes"))
    return [
        i
        for i, r in enumerate(takes)
        if (subjects is None or r["subject"] in subjects)
        and (speeds is None or r["speed"] in speeds)
        and (numbers is None or r["take"] in numbers)
    ]


def _import_dollar(selection: dict, out: Path, log) -> None:
    """``cernet data import`` of the $1 logs with ``selection``, checked against ``selected``."""
    from harness import SHARED

    from cernet_cli.data.dataset import load_dataset

    if not out.exists():
        flags = [x for key, v in selection.items() for x in (f"--{key}", v)]
        cernet("data", "import", SHARED / "data" / "dollar_unistroke" / "xml_logs", *flags, "--out", out, log=log)
    takes = load_dataset(out).takes or []
    if not takes or len(selected(takes, selection)) != len(takes):
        raise SystemExit(f"{out}: holds takes outside the selection {selection}; remove it and rerun")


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
    if name.startswith("dollar-"):
        kind, k, person = parse_dollar(name)
        train_sel, query_sel = dollar_selections(kind, k, person)
        train, query = work / "train.npz", work / "query.npz"
        _import_dollar(train_sel, train, log)
        _import_dollar(query_sel, query, log)
        return str(train), ["--from", str(query)], f"$1 logs, {kind}" + (f" k={k}" if k else "") + f", {person}"
    raise SystemExit(f"unknown protocol {name!r}")


def _load() -> list[float]:
    """The machine's 1-minute load average (``uptime``), beside each wall time."""
    return round(os.getloadavg()[0], 2)


def run(name: str, a, log) -> dict:
    from cernet_cli.files import write_json

    work = Path(a.models) / "as_user" / name
    kept = work / "row.json"
    if name.startswith("dollar-") and kept.exists():  # a person finished before: read back, nothing run
        row = json.loads(kept.read_text())
        given = {"train": shlex.split(a.train_args or ""), "infer": shlex.split(a.infer_args or "")}
        if row.get("given") != given:
            raise SystemExit(f"{work} was run with {row.get('given')}, not {given}: give another --models or remove it")
        print(f"  (read back from {kept})", flush=True)
        return row
    data, queries, desc = prepare(name, work, a, log)
    model, js = work / "model", work / "infer.json"
    extra = shlex.split(a.train_args or "")
    load = {"train_start": _load()}
    if not any(model.glob(CHECKPOINT_GLOB)):
        shutil.rmtree(model, ignore_errors=True)
        train_s = cernet("train", "--data", data, "--out", model, *extra, log=log)
        load["train_end"] = _load()
    else:
        train_s = None
    for p in model.glob(SEED_PREFIX + "*" + RECOGNITION_SUFFIX):  # calibrated by infer itself, as for a user
        p.unlink()
    infer_extra = shlex.split(a.infer_args or "")
    load["infer_start"] = _load()
    infer_s = cernet("infer", "--model", model, *queries, *infer_extra, "--json", js, log=log)
    load["infer_end"] = _load()
    s = json.loads(js.read_text())
    row = _row(s, desc, data, model, queries, extra, infer_extra, train_s, infer_s)
    row["load"] = load
    if name.startswith("dollar-"):
        kind, k, person = parse_dollar(name)
        row.update(kind=kind, k=k, person=person, epochs=_epochs(model))
        write_json(kept, row)
    return row


def _epochs(model: Path) -> int | None:
    """The epochs the bare ``cernet train`` chose (run.json's resolved config)."""
    from cernet_cli.run_layout import RUN_JSON

    try:
        return json.loads((model / RUN_JSON).read_text())["config"].get("epochs")
    except (OSError, KeyError, ValueError, AttributeError):
        return None


def _row(s: dict, desc, data, model, queries, extra, infer_extra, train_s, infer_s) -> dict:
    """The table's row from ``cernet infer --json``'s summary ``s``."""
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
        "top2": [_at(s["accuracy_vs_fraction"], f, "top2") for f in FRACTIONS],
        "ece": [cal[f]["ece"] for f in FRACTIONS],
        "ece_floor": [cal[f]["ece_floor"] for f in FRACTIONS],  # a calibrated predictor's ECE here
        "ece_p": [cal[f]["ece_p"] for f in FRACTIONS],
        "auroc": [cal[f]["auroc"] for f in FRACTIONS],
        "dtw_nn": [r["top1"] for r in s.get("dtw_nn") or []],
        "dtw_nn_top2": [r.get("top2") for r in s.get("dtw_nn") or []],
    }


def _at(rows, f, key="top1"):
    return min(rows, key=lambda r: abs(r["fraction"] - f))[key]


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


def _metric_cells(r: dict) -> str:
    """The table's Top-1, DTW-1NN, Top-2, DTW-1NN Top-2, ECE (floor) and AUROC cells of a row (a
    person's, or the mean over people)."""
    cells = [" / ".join(_f(v) for v in r[key]) for key in ("top1", "dtw_nn", "top2", "dtw_nn_top2")]
    cells.append(" / ".join(f"{_f(e)} ({_f(q)})" for e, q in zip(r["ece"], r["ece_floor"])))
    cells.append(" / ".join(_f(v) for v in r["auroc"]))
    return " | ".join(cells)


def _f(v) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def _mean(values) -> float | None:
    v = [x for x in values if x is not None]
    return sum(v) / len(v) if v else None


def people_summary(rows: list[dict]) -> dict:
    """The mean over people and the worst person of one protocol's rows (each with ``person``):
    per fraction the lowest Top-1, the lowest Top-1 - DTW-1NN, the highest ECE, the lowest AUROC,
    each with its person."""

    def worst(key, pick, diff=False):
        out = []
        for i in range(len(FRACTIONS)):
            vals = [
                ((r[key][i] - r["dtw_nn"][i]) if diff else r[key][i], r["person"])
                for r in rows
                if r[key][i] is not None and (not diff or len(r["dtw_nn"]) > i)
            ]
            out.append(pick(vals) if vals else (None, None))
        return out

    mean = {key: [_mean(r[key][i] for r in rows if len(r[key]) > i) for i in range(len(FRACTIONS))] for key in _KEYS}
    mean.update(queries=sum(r["trials"] for r in rows), train_s=_mean(r["train_s"] for r in rows))
    mean["infer_s"] = _mean(r["infer_s"] for r in rows)
    return {
        "people": [r["person"] for r in rows],
        "mean": mean,
        "worst": {
            "top1": worst("top1", min),
            "top1_minus_dtw_nn": worst("top1", min, diff=True),
            "ece": worst("ece", max),
            "auroc": worst("auroc", min),
        },
    }


_KEYS = ("top1", "top2", "dtw_nn", "dtw_nn_top2", "ece", "ece_floor", "auroc")


def people_table(protocols: dict) -> str:
    """The $1 protocols' markdown: per protocol a row per person, the mean over people and the worst."""
    groups: dict[str, list[dict]] = {}
    for name, r in protocols.items():
        if "person" in r:
            groups.setdefault(name.rsplit(":", 1)[0], []).append(r)
    out = []
    for group, rows in groups.items():
        rows = sorted(rows, key=lambda r: r["person"])
        out += [
            f"### {group} ({len(rows)} of {len(PEOPLE)} people)",
            "",
            "| person (queries) | Top-1 25/50/75/100 % | DTW-1NN | Top-2 | DTW-1NN Top-2 | ECE (calibrated floor) "
            "| AUROC | T | epochs | train s (load) | infer s (load) |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            ld = r.get("load", {})
            given = "" if r["defaults"] else "; " + "; ".join(f"{c} " + " ".join(v) for c, v in r["given"].items() if v)
            out.append(
                f"| {r['person']} ({r['trials']}{given}) | "
                + _metric_cells(r)
                + f" | {format(r['temperature'], '.3g') if r['calibrated'] else 'NOT calibrated'} | {r.get('epochs')} | "
                + ("reused" if r["train_s"] is None else f"{r['train_s']:.0f} ({ld.get('train_start')}-{ld.get('train_end')})")
                + " | "
                f"{r['infer_s']:.0f} ({ld.get('infer_start')}-{ld.get('infer_end')}) |"
            )
        sm = people_summary(rows)
        m, w = sm["mean"], sm["worst"]
        out.append(
            f"| **mean over {len(rows)}** ({m['queries']}) | "
            + _metric_cells(m)
            + " | | | "
            + " | ".join("n/a" if m[t] is None else f"{m[t]:.0f}" for t in ("train_s", "infer_s"))
            + " |"
        )

        def who(pairs):
            return " / ".join(f"{_f(v)} {p}" if p else "n/a" for v, p in pairs)

        out.append(
            f"| **worst person** | {who(w['top1'])} | Top-1 - DTW-1NN: {who(w['top1_minus_dtw_nn'])} | | | "
            f"{who(w['ece'])} | {who(w['auroc'])} | | | | |"
        )
        out.append("")
    return "\n".join(out)


def people_markdown(out: dict, a) -> str:
    """``--md``: the command, the date and the machine's load, then ``people_table``."""
    import datetime

    cmd = "OMP_NUM_THREADS=1 nice -n 10 python bench/recognition.py --as-user --protocols " + a.protocols
    cmd += "".join(f" --{o}-args {shlex.quote(v)}" for o, v in (("train", a.train_args), ("infer", a.infer_args)) if v)
    cmd += f" --models {a.models} --json {a.json} --md {a.md}"
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    return (
        "# Recognition on ten real people's $1 gestures, as a user runs it\n\n"
        "A bare `cernet train` and a bare `cernet infer --from` (bench/recognition_user.py, its protocols in the "
        "module docstring); ECE in brackets: what calibrated confidences score on the same queries; worst person: "
        "per fraction the lowest Top-1, the lowest Top-1 minus DTW-1NN, the highest ECE, the lowest AUROC; AUROC n/a: "
        "no error at that fraction (nothing to rank; the mean is over the people with one); load: "
        "the 1-minute load average at the start and the end of the command (a shared machine).\n\n"
        f"    {cmd}\n\n"
        f"Written {datetime.date.today().isoformat()} at {head or 'an unknown commit'} (the rows: each one's own run).\n\n"
        + people_table(out["protocols"])
        + "\n"
    )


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
            if getattr(a, "md", None):
                from cernet_cli.files import write_text

                write_text(Path(a.md), people_markdown(out, a))
    print(table(out["protocols"]))
