"""The paper's evaluation from runs the tool made: Table II, Table III (simulation), figures.

``evaluate(runs, data, backend)`` takes run folders of ``cernet train`` (one preset each, several
seeds) and measures, for every preset:

- **Table II**: the minimum training loss of each seed (``seed_NN.json``, read by
  ``training.runs.load_run``), mean ± sd over seeds.
  Our loss is Eq. 7 averaged over time steps and letters, in the scaled units ([-0.9, 0.9]) the
  network is trained in (see ``training/rules/bptt.py``); the paper does not state its normalisation.
- **Table III, simulation column**: every seed generates every letter in *closed loop* on the
  backend (``experiments.generate.generate``: the model predicts, the simulated arm moves, the
  measured tip position is fed back), and the generated (measured) path is compared with the training letter
  by the paper's DTW (``metrics.dtw.dtw_matrix``: dtaidistance ``dtw.distance`` per axis, metres).
  Mean ± sd over 26 letters x 3 axes x seeds.  The open-loop DTW of the model alone (no robot,
  no feedback) is reported beside it.
- **single vs multi** at each size (A-D, B-E, C-F): Mann-Whitney U (two-sided, and one-sided
  "multi lower") and Welch's t on the per-letter DTWs (mean over the axes, one value per letter
  and seed).
- the peer: a DMP per letter (``baselines.dmp.reproduce``), its rollout scored open loop and played
  through the same backend (``robot.loop.play_through``), with its fit and rollout time;
- figures: letters b, e, k, l, m generated vs training for each preset; loss curves; the
  perturbation figure (layer errors over time with the disturbance shaded, and the path);
- a Markdown report (``report/markdown.py``) embedding them, and every number as a dict (``--json``).

What is measured besides the tables (the peers, the perturbation, the figure letters) is an
``EvaluateConfig``, ``evaluate``'s one way in for them.

Standard deviations are sample sd (ddof = 1) when there is more than one value.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from cernet_cli import constants as K
from cernet_cli.data.dataset import Dataset, DatasetError, load_dataset
from cernet_cli.data.truth import truth_array
from cernet_cli.experiments.generate import generate
from cernet_cli.experiments.physics import physics_columns, physics_report, wants_physics_columns
from cernet_cli.experiments.record import check_options
from cernet_cli.files import write_json
from cernet_cli.metrics.dtw import dtw_matrix
from cernet_cli.metrics.recovery import Perturbation
from cernet_cli.readers import settings
from cernet_cli.report.figures import letters_figure, loss_figure, perturbation_figure
from cernet_cli.report.markdown import Report, fmt_p, fmt_pm
from cernet_cli.robot.loop import play_through
from cernet_cli.training.runs import Run, load_run

FIGURE_LETTERS = "beklm"  # the paper's Fig. 4 letters (b, e, k, l, m)


PERTURB_LETTER = "b"


def _mean_sd(v) -> tuple[float, float]:
    v = np.asarray(v, dtype=float).ravel()
    v = v[np.isfinite(v)]  # a letter a safety stop failed has no score (NaN)
    if not v.size:
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


# --- Table II -------------------------------------------------------------------------------
def loss_table(runs: list[Run]) -> dict:
    out = {}
    for r in runs:
        m, s = _mean_sd(r.min_loss)
        paper = K.PAPER_MIN_LOSS_E3.get(r.preset)
        out[r.preset] = {
            "name": r.name,
            "nodes": r.nodes,
            "params": r.params,
            "paper_params": K.PRESETS[r.preset].paper_params if r.preset in K.PRESETS else None,
            "seeds": r.seeds,
            "n_seeds": len(r.seeds),
            "min_loss": r.min_loss,
            "best_epoch": r.best_epoch,
            "epochs": int(max(len(h) for h in r.histories)),
            "mean": m,
            "sd": s,
            "paper_mean": paper[0] * 1e-3 if paper else None,
            "paper_sd": paper[1] * 1e-3 if paper else None,
        }
    return out


def compare(single: np.ndarray, multi: np.ndarray) -> dict:
    """Tests on per-letter DTW samples (one value per letter and seed): is multi lower?"""
    from scipy import stats

    a, b = np.asarray(single, float).ravel(), np.asarray(multi, float).ravel()
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]  # letters failed by a safety stop left out
    u2 = stats.mannwhitneyu(b, a, alternative="two-sided")
    u1 = stats.mannwhitneyu(b, a, alternative="less")
    t = stats.ttest_ind(b, a, equal_var=False)
    return {
        "n_single": int(a.size),
        "n_multi": int(b.size),
        "median_single": float(np.median(a)),
        "median_multi": float(np.median(b)),
        "mean_single": float(a.mean()),
        "mean_multi": float(b.mean()),
        "multi_better": bool(b.mean() < a.mean()),
        "mannwhitney_u": float(u2.statistic),
        "mannwhitney_p": float(u2.pvalue),
        "mannwhitney_p_multi_lower": float(u1.pvalue),
        "welch_t": float(t.statistic),
        "welch_p": float(t.pvalue),
    }


# --- the whole evaluation -------------------------------------------------------------------
def _pick(runs: list[Run], multi: bool) -> Run | None:
    """The largest run of one kind (multi or single), preferring paper presets F / C."""
    pref = ["F", "E", "D"] if multi else ["C", "B", "A"]
    for p in pref:
        for r in runs:
            if r.preset == p:
                return r
    cand = [r for r in runs if r.is_multi == multi]
    return max(cand, key=lambda r: r.params) if cand else None


@dataclass(frozen=True)
class EvaluateConfig:
    """What an evaluation measures besides Tables II and III (``evaluate``'s settings), checked
    once when built (a ValueError names the field)."""

    dmp: bool = True  # the DMP peer
    promp: bool = False  # the ProMP peer
    dmp_weights: int | None = None  # basis functions per axis of the peers (None: baselines.dmp's default)
    perturb: bool = True  # the perturbation experiment and its figure
    perturbation: Perturbation | None = None  # None: an offset of 3 cm along x (the paper's kind)
    figure_letters: str = FIGURE_LETTERS
    perturb_letter: str = PERTURB_LETTER
    command: str | None = None  # the command line the report shows

    def __post_init__(self) -> None:
        spec: dict = {"dmp": "bool", "promp": "bool", "perturb": "bool", "figure_letters": "str", "perturb_letter": "str"}
        spec.update({"dmp_weights": ("int", None, 1)} if self.dmp_weights is not None else {})
        spec.update({"command": "str"} if self.command is not None else {})
        check_options(self, spec, ValueError)
        if self.perturbation is not None and not isinstance(self.perturbation, Perturbation):
            raise ValueError(
                f"EvaluateConfig: perturbation must be a Perturbation or None, got {type(self.perturbation).__name__}"
            )


def evaluate(
    run_dirs,
    data: str | Path | Dataset = "builtin",
    backend: str = "sim",
    backend_opts: dict | None = None,
    out: str | Path = "reports/evaluate",
    config: EvaluateConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Evaluate run folders (one preset each) on ``data`` through ``backend``; write the report.

    ``config`` (an ``EvaluateConfig``; None: its defaults) says what is measured besides the tables,
    e.g. ``evaluate(runs, config=EvaluateConfig(dmp=False, perturb=False))``.  Returns every number as a JSON-ready dict (``"report"`` is the Markdown path).
    """
    from cernet_cli.compute import apply_threads

    config = settings(config, EvaluateConfig, "evaluate(): config")
    apply_threads(0)  # per-step ops are tiny: one thread (see cernet_cli.compute)
    return _evaluate(run_dirs, data, backend, backend_opts, out, config, progress)


def _evaluate(run_dirs, data, backend, backend_opts, out, cfg: EvaluateConfig, progress) -> dict:
    from cernet_cli.robot.loop import session
    from cernet_cli.robot.registry import make_backend

    say = progress or (lambda msg: None)
    out = Path(out)
    runs = [load_run(d) for d in run_dirs]  # bad run folders fail before anything is written
    out.mkdir(parents=True, exist_ok=True)
    ids = [r.preset for r in runs]
    if len(set(ids)) != len(ids):
        raise ValueError(f"two run folders have the same preset ({', '.join(ids)}); give one folder per preset")
    takes = load_dataset(data)
    ds = takes.first_per_class()
    t_start = time.perf_counter()

    # --- Table II
    table2 = loss_table(runs)

    # --- Table III: closed loop through the backend, every seed, every letter
    be = make_backend(backend, backend_opts or {})
    with session(be):
        table3, per_letter, gen_fig = _table3(runs, ds, be, backend, cfg.figure_letters, say)
        perturb_out = _perturbation(runs, ds, be, cfg, out, say) if cfg.perturb else None
        peers = _peers(ds, be, cfg, say)
        physics = (
            physics_columns(runs, ds, be, table3, per_letter, out, cfg.figure_letters, say)
            if wants_physics_columns(backend, be)
            else None
        )  # issue 24: beside the kinematic column

    fidelity = _fidelity(runs, takes, say)

    # --- single vs multi
    tests = []
    for s_id, m_id in K.SINGLE_VS_MULTI:
        if s_id in per_letter and m_id in per_letter:
            tests.append({"single": s_id, "multi": m_id, **compare(per_letter[s_id], per_letter[m_id])})

    # --- figures
    figures = {}
    if gen_fig:
        refs = next(iter(gen_fig.values()))
        rows = {f"{k} {table3[k]['name']}": v[0] for k, v in gen_fig.items()}
        figures["letters"] = letters_figure(
            rows,
            refs[1],
            "".join(refs[2]),
            out / "letters_generated.png",
            f"closed loop on {backend}: generated (measured) vs training",
        ).name
    figures["loss"] = loss_figure(runs, out / "loss_curves.png").name
    if perturb_out and "figure" in perturb_out:
        figures["perturbation"] = perturb_out["figure"]

    result = {
        "runs": {r.preset: str(r.path) for r in runs},
        "data": str(data) if not isinstance(data, Dataset) else data.metadata.get("source"),
        "backend": backend,
        "backend_opts": backend_opts or {},
        "loss_normalisation": "Eq. 7 averaged over time steps and letters, scaled units [-0.9, 0.9]",
        "dtw_convention": "dtaidistance dtw.distance per axis (metres) between the measured closed-loop "
        "path and the training letter; mean/sd over letters x 3 axes x seeds",
        "table2": table2,
        "table3_sim": table3,
        "table3_physics": physics,
        "single_vs_multi": tests,
        "peers": peers,
        "perturbation": perturb_out,
        "figures": figures,
        "fidelity": fidelity,
        "wall_s": round(time.perf_counter() - t_start, 2),
    }
    result["report"] = str(write_report(result, out, cfg.command))
    write_json(out / "evaluation.json", result, indent=1)
    return result


def closed_loop_going_on(mem, be, labels, failed: list, **where) -> np.ndarray:
    """``generate`` ``labels`` on ``be``: the measured paths (K, T, 3).  In simulation a letter that
    trips a safety stop is failed (a NaN row, ``{**where, letter, reason}`` appended to ``failed``)
    and the next letters go on; on a real robot the stop stays a stop (raised)."""
    from cernet_cli.experiments.generate import GenerationAborted

    observed = np.full((len(labels), mem.steps, 3), np.nan)
    i = 0
    while i < len(labels):
        try:
            g = generate(mem, be, labels[i:])
        except GenerationAborted as e:
            if not (be.features.simulated and _safety_stop(e)):
                raise
            n = sum(d == mem.steps for d in e.partial.steps_done)  # letters finished before the stop
            observed[i : i + n] = e.partial.observed[:n]
            failed.append({**where, "letter": labels[i + n], "reason": str(e)})
            i += n + 1
            continue
        if g.interrupted:
            raise KeyboardInterrupt
        observed[i:] = g.observed
        break
    return observed


def _safety_stop(e: BaseException) -> bool:
    from cernet_cli.robot.loop import SafetyStop

    return isinstance(e, SafetyStop) or isinstance(e.__cause__, SafetyStop)


def _dtw_measured(observed: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``dtw_matrix`` of the letters that were measured; NaN rows (failed letters) stay NaN."""
    D = np.full(observed.shape[:1] + (3,), np.nan)
    ok = np.isfinite(observed).all(axis=(1, 2))
    if ok.any():
        D[ok] = dtw_matrix(observed[ok], ref[ok])
    return D


def _table3(runs, ds, be, backend, figure_letters, say):
    """Every seed of every run in closed loop through ``be``: the paper's DTW per letter and axis."""
    from cernet_cli.model.memory import load_model

    table3, per_letter, gen_fig, timings = {}, {}, {}, {}
    for r in runs:
        seeds_dtw, seeds_ol, failed = [], [], []
        for s in r.seeds:
            mem = load_model(r.path, seed=s)
            labels = [c for c in mem.classes if c in ds.classes]
            if not labels:
                raise DatasetError(f"{r.path}: the data have none of this model's classes")
            ref = truth_array(ds, labels, mem.steps)
            say(f"{r.preset} seed {s}: closed loop on {backend} ({len(labels)} letters)")
            t0 = time.perf_counter()
            observed = closed_loop_going_on(mem, be, labels, failed, seed=s)
            timings.setdefault(r.preset, []).append((time.perf_counter() - t0) / len(labels))
            seeds_dtw.append(_dtw_measured(observed, ref))
            seeds_ol.append(dtw_matrix(mem.open_loop(labels), ref))
            if s == r.seeds[int(np.argmin(r.min_loss))]:  # the figure shows the best seed
                idx = [labels.index(c) for c in figure_letters if c in labels]
                gen_fig[r.preset] = (observed[idx], ref[idx], [labels[i] for i in idx])
        D, O = np.stack(seeds_dtw), np.stack(seeds_ol)  # (S, K, 3)
        m, sd = _mean_sd(D)
        om, osd = _mean_sd(O)
        paper = K.PAPER_DTW_SIM_E1.get(r.preset)
        per_letter[r.preset] = D.mean(axis=2)  # (S, K)
        table3[r.preset] = {
            "name": r.name,
            "letters": labels,
            "n_seeds": len(r.seeds),
            "mean": m,
            "sd": sd,
            "paper_mean": paper[0] * 0.1 if paper else None,
            "paper_sd": paper[1] * 0.1 if paper else None,
            "open_loop_mean": om,
            "open_loop_sd": osd,
            "per_seed_mean": _nanmean(D, (1, 2)).tolist(),
            "per_letter_mean": dict(zip(labels, _nanmean(D, (0, 2)).tolist())),
            "per_axis_mean": _nanmean(D, (0, 1)).tolist(),
            "failed": failed,  # safety stops (simulation): seed, letter, reason
            "ms_per_letter": 1e3 * float(np.mean(timings[r.preset])),
            "dtw": D.tolist(),  # (seeds, letters, axes)
        }

    return table3, per_letter, gen_fig


def _nanmean(D: np.ndarray, axis) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        n = np.isfinite(D).sum(axis=axis)
        return np.where(n > 0, np.nansum(D, axis=axis) / np.maximum(n, 1), np.nan)


def _fidelity(runs, takes: Dataset, say) -> dict:
    """The memory fidelity of each run's best seed on every take of the data (experiments/fidelity.py)."""
    from cernet_cli.experiments.fidelity import model_fidelity
    from cernet_cli.model.memory import load_model

    out = {}
    for r in runs:
        mem = load_model(r.path)
        if sum(label in mem.classes for label in takes.labels) < 2:
            continue
        say(f"{r.preset}: memory fidelity on {len(takes)} takes")
        f = model_fidelity(mem, takes)
        out[r.preset] = {k: v for k, v in f.items() if k not in ("regeneration", "spread")}
    return out


def _perturbation(runs, ds, be, cfg: EvaluateConfig, out, say):
    """The largest multi-layer model beside the largest single-layer one, disturbed; the figure."""
    from cernet_cli.model.memory import load_model

    multi, single = _pick(runs, True), _pick(runs, False)
    main = multi or single
    if main is None:
        return None
    from cernet_cli.experiments.perturb import perturb as perturb_api

    p = cfg.perturbation or Perturbation(kind="offset", size=0.03, direction="x")
    models = {f"{main.preset} {main.name}": load_model(main.path)}
    if single is not None and single is not main:
        models[f"{single.preset} {single.name}"] = load_model(single.path)
    letters = [c for c in cfg.figure_letters if c in ds.classes and c in models[next(iter(models))].classes]
    say(f"perturbation ({p.kind}, {p.size * 100:.0f} cm, steps {p.start}-{p.end}) on {''.join(letters)}")
    from cernet_cli.robot.backend import BackendError

    try:
        res = perturb_api(models, be, letters, p, truth=ds, open_loop=True)
    except BackendError as e:
        if not (be.features.simulated and _safety_stop(e)):
            raise
        return {"perturbation": p.to_dict(), "letters": letters, "failed": str(e)}
    perturb_out = {
        "perturbation": res["perturbation"],
        "tolerance": res["tolerance"],
        "letters": letters,
        "modes": {
            k: {"summary": v["summary"], "dtw_unperturbed": v["dtw_unperturbed"], "per_letter": v["per_letter"]}
            for k, v in res["modes"].items()
        },
    }
    li = letters.index(cfg.perturb_letter) if cfg.perturb_letter in letters else 0
    names = list(res["runs"])

    def one(g):
        import copy

        h = copy.copy(g)
        for a in ("observed", "predictions", "commands", "eps", "layer_error"):
            setattr(h, a, getattr(g, a)[li : li + 1])
        return h

    clean, pert = (one(x) for x in res["runs"][names[0]])
    others = {n: tuple(one(x) for x in res["runs"][n]) for n in names[1:]}
    ref_l = truth_array(ds, [letters[li]], clean.observed.shape[1])[0]
    perturb_fig = perturbation_figure(
        clean,
        pert,
        ref_l,
        p,
        out / "perturbation.png",
        others=others,
        title=f"{names[0]}, letter {letters[li]!r}: {p.kind} of {p.size * 100:.0f} cm along "
        f"{np.round(p.direction, 2).tolist()} at steps {p.start}-{p.end} (shaded)",
    )
    perturb_out["figure"] = perturb_fig.name

    return perturb_out


def _peers(ds, be, cfg: EvaluateConfig, say):
    """The DMP / ProMP peers: open-loop rollout, and played through the same backend."""
    from cernet_cli.baselines.dmp import DEFAULT_WEIGHTS, reproduce

    peers = {}
    if cfg.dmp or cfg.promp:
        ref_all = truth_array(ds, ds.classes, ds.steps)
        for method in [m for m, on in (("dmp", cfg.dmp), ("promp", cfg.promp)) if on]:
            say(f"{method.upper()} peer: fitting {len(ds.classes)} letters")
            res = reproduce(ref_all, ds.dt, method, cfg.dmp_weights or DEFAULT_WEIGHTS)
            played = play_through(be, res.trajectories)
            D_open, D_played = dtw_matrix(res.trajectories, ref_all), dtw_matrix(played, ref_all)
            peers[method] = {
                "n_weights": res.n_weights,
                **res.timing(),
                "open_mean": _mean_sd(D_open)[0],
                "open_sd": _mean_sd(D_open)[1],
                "mean": _mean_sd(D_played)[0],
                "sd": _mean_sd(D_played)[1],
                "per_letter_mean": dict(zip(ds.classes, D_played.mean(axis=1).tolist())),
                "dtw": D_played.tolist(),
            }

    return peers


# --- the report -----------------------------------------------------------------------------
def _fidelity_section(rep, fidelity: dict | None) -> None:
    if not fidelity:
        return
    rep.heading("Memory fidelity")
    rep.text(
        "Median DTW (x 1e-1) of each training take's open-loop regeneration (with that take's class "
        "vector) to it, over the median DTW of each take to the nearest other take; ratio < 1: the "
        'memory is closer to a take than the nearest other take is (best seed). "class mean": the '
        "ratio of a memory that regenerates each class's step-by-step mean take (only where every "
        "class has several takes): at or above it, the memory draws at best each class's average."
    )
    rep.table(
        ["preset", "ratio", "class mean", "regeneration", "nearest other take", "against", "class vectors"],
        [
            [
                k,
                f"{f['ratio']:.2f}",
                "-" if f.get("ratio_class_mean") is None else f"{f['ratio_class_mean']:.2f}",
                f"{f['regeneration_median'] * 10:.3f}",
                f"{f['spread_median'] * 10:.3f}",
                f["against"],
                f["class_vectors"],
            ]
            for k, f in fidelity.items()
        ],
    )


def write_report(res: dict, out: Path, command: str | None = None) -> Path:
    rep = Report("CERNet evaluation", out)
    rep.text(
        f"Runs: {', '.join(f'{k} = `{v}`' for k, v in res['runs'].items())}; data `{res['data']}`; "
        f"backend `{res['backend']}` {res['backend_opts'] or ''}."
    )
    if command:
        rep.code(command, "sh")

    _tables_section(rep, res)
    _report_failed(rep, res)
    if res["peers"]:
        rep.text(
            "The peer is one movement primitive per letter (movement-primitives), fitted to that letter, "
            "rolled out, and played through the same backend (its 'closed loop' column is that played "
            "path; 'open loop' is the rollout itself)."
        )

    physics_report(rep, res, out)
    if res["single_vs_multi"]:
        rep.heading("Single vs multi at each size")
        rep.text(
            "Per-letter DTW (mean over axes), one value per letter and seed. Mann-Whitney U two-sided "
            "and one-sided (multi lower), Welch's t two-sided."
        )
        rep.table(
            ["pair", "mean single", "mean multi", "multi better", "U", "p (MWU)", "p (MWU, multi lower)", "p (Welch)"],
            [
                [
                    f"{t['single']} vs {t['multi']}",
                    f"{t['mean_single'] * 10:.3f}",
                    f"{t['mean_multi'] * 10:.3f}",
                    "yes" if t["multi_better"] else "no",
                    f"{t['mannwhitney_u']:.0f}",
                    fmt_p(t["mannwhitney_p"]),
                    fmt_p(t["mannwhitney_p_multi_lower"]),
                    fmt_p(t["welch_p"]),
                ]
                for t in res["single_vs_multi"]
            ],
        )

    _fidelity_section(rep, res.get("fidelity"))
    figs = res["figures"]
    if "letters" in figs:
        rep.heading("Letters b, e, k, l, m: generated vs training")
        rep.image(out / figs["letters"], "closed loop, best seed of each preset; blue = training, orange = generated")
    _perturbation_section(rep, res.get("perturbation"), figs, out)
    rep.heading("Loss curves")
    rep.image(out / figs["loss"], "training loss per epoch, mean over seeds (band = min..max)")
    rep.text(f"Evaluation took {res['wall_s']:.0f} s.")
    return rep.write()


def _tables_section(rep: Report, res: dict) -> None:
    """Tables II and III of the report (with the peers' rows)."""
    rep.heading("Table II: minimum training loss (x 1e-3)")
    rep.text(
        f"Ours: {res['loss_normalisation']}; mean ± sd over seeds. The paper does not state its "
        "normalisation, so compare the ordering more than the values."
    )
    rows = []
    for k, v in res["table2"].items():
        rows.append(
            [
                f"{k} {v['name']}",
                v["nodes"],
                f"{v['params']:,} ({v['paper_params'] or '–'})",
                f"{v['n_seeds']} x {v['epochs']}",
                fmt_pm(v["mean"], v["sd"], 1e3),
                fmt_pm(v["paper_mean"], v["paper_sd"], 1e3),
            ]
        )
    rep.table(["preset", "nodes", "params (paper)", "seeds x epochs", "ours", "paper"], rows)

    rep.heading("Table III: DTW in simulation (x 1e-1)")
    rep.text(
        f"{res['dtw_convention']}. Closed loop = the measured position of the simulated arm is fed "
        "back each step; open loop = the model alone, no robot, no feedback."
    )
    rows = []
    for k, v in res["table3_sim"].items():
        rows.append(
            [
                f"{k} {v['name']}",
                v["n_seeds"],
                fmt_pm(v["mean"], v["sd"], 10),
                fmt_pm(v["paper_mean"], v["paper_sd"], 10),
                fmt_pm(v["open_loop_mean"], v["open_loop_sd"], 10),
                f"{v['ms_per_letter']:.0f}",
            ]
        )
    for k, v in res["peers"].items():
        rows.append(
            [
                f"peer: {k.upper()} ({v['n_weights']} weights/axis)",
                "–",
                fmt_pm(v["mean"], v["sd"], 10),
                "–",
                fmt_pm(v["open_mean"], v["open_sd"], 10),
                f"fit {v['fit_ms_per_letter']:.1f} + rollout {v['rollout_ms_per_letter']:.1f}",
            ]
        )
    rep.table(["model", "seeds", "closed loop (ours)", "paper (sim)", "open loop", "ms / letter"], rows)


def _perturbation_section(rep: Report, pert: dict | None, figs: dict, out: Path) -> None:
    """The report's perturbation section: what was done, the recovery table, the figure."""
    if not pert or "failed" in pert:  # a failed one: _report_failed says why
        return
    rep.heading("Perturbation")
    p = pert["perturbation"]
    rep.text(
        f"{p['kind']} of {p['size'] * 100:.1f} cm along {np.round(p['direction'], 2).tolist()} at steps "
        f"{p['start']}-{p['end']} on letters {''.join(pert['letters'])}; recovery = steps after the "
        f"disturbance until the measured path stays within {pert['tolerance'] * 1000:.0f} mm of the "
        "unperturbed one."
    )
    if p["kind"] == "offset":
        rep.text(
            "The offset is added to the observation the model sees (as in the paper); the open-loop "
            "playback ignores observations, so it is the unaffected baseline."
        )
    rows = []
    first = next(iter(pert["modes"]))
    for k, v in pert["modes"].items():
        s = v["summary"]
        rows.append(
            [
                f"{first} (open loop)" if k == "open_loop" else f"{k} (closed loop)",
                f"{s['peak_deviation_mean'] * 100:.2f}",
                "–" if s["recovery_steps_mean"] is None else f"{s['recovery_steps_mean']:.1f}",
                s["not_recovered"],
                f"{s['dtw_after_mean'] * 10:.3f}",
                f"{s['dtw_after_unperturbed_mean'] * 10:.3f}",
                f"{v['dtw_unperturbed'] * 10:.3f}",
            ]
        )
    rep.table(
        [
            "model",
            "peak dev (cm)",
            "recovery (steps)",
            "not recovered",
            "DTW after (x1e-1)",
            "DTW after, clean (x1e-1)",
            "DTW clean (x1e-1)",
        ],
        rows,
    )
    if "perturbation" in figs:
        rep.image(out / figs["perturbation"], "layer errors (disturbance shaded), deviation, path")


def _report_failed(rep: Report, res: dict) -> None:
    """The letters a safety stop failed in simulation (left out of the means), with the reason."""
    rows = [[k, f["seed"], f["letter"], f["reason"]] for k, v in res["table3_sim"].items() for f in v.get("failed", [])]
    if rows:
        rep.text(
            f"{len(rows)} letter run(s) tripped a safety stop in simulation and are reported as failed: "
            "they are left out of the means above, and the evaluation went on."
        )
        rep.table(["model", "seed", "letter", "reason"], rows)
    if (res.get("perturbation") or {}).get("failed"):
        rep.text(f"The perturbation run failed in simulation, a safety stop: {res['perturbation']['failed']}")
