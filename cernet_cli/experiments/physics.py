"""Table III on a physics backend, beside the kinematic simulator (issue 24).

When ``cernet evaluate --backend B`` runs on a simulated backend other than the kinematic ``sim``
(``--backend mujoco``: the arm as a body), Table III's closed-loop column is already that
backend's.  ``physics_columns`` adds, for every preset and seed:

- **physics, open loop**: the model's own predictions (no observation fed back) sent to the same
  arm, and the *measured* path scored (what an open-loop controller draws with this arm);
- **kinematic, closed loop**: the same generation on ``sim`` (the column of the paper's
  simulation), so the two columns sit side by side;
- **closed vs open loop on physics**: Mann-Whitney U (two-sided, and one-sided "closed lower") on
  the per-letter DTWs (mean over the axes, one value per letter and seed; n = letters x seeds).

Single vs multi on physics are the evaluation's own tests (they use the backend's closed loop).
``physics_report`` writes the section of the report, with a figure of the letters drawn on both
backends (the best seed of each preset).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from cernet_cli import constants as K
from cernet_cli.data.truth import truth_array
from cernet_cli.experiments.generate import generate
from cernet_cli.metrics.dtw import dtw_matrix

KINEMATIC = "sim"


def wants_physics_columns(backend_name: str, be) -> bool:
    """A physics simulator (``Features.physics``) that is not the kinematic one: its columns go beside ``sim``'s."""
    return backend_name != KINEMATIC and bool(be.features.simulated and be.features.physics)


def closed_vs_open(closed: np.ndarray, opened: np.ndarray) -> dict:
    """Mann-Whitney U on per-letter DTW samples: is closed loop lower than open loop?"""
    from scipy import stats

    a, b = np.asarray(closed, float).ravel(), np.asarray(opened, float).ravel()
    two = stats.mannwhitneyu(a, b, alternative="two-sided")
    one = stats.mannwhitneyu(a, b, alternative="less")
    return {
        "n_closed": int(a.size),
        "n_open": int(b.size),
        "mean_closed": float(a.mean()),
        "mean_open": float(b.mean()),
        "median_closed": float(np.median(a)),
        "median_open": float(np.median(b)),
        "closed_better": bool(a.mean() < b.mean()),
        "mannwhitney_u": float(two.statistic),
        "mannwhitney_p": float(two.pvalue),
        "mannwhitney_p_closed_lower": float(one.pvalue),
    }


def _mean_sd(v) -> tuple[float, float]:
    v = np.asarray(v, float).ravel()
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _figure_rows(figs: dict, be, backend: str, preset: str, figure_letters: str) -> dict:
    """The figure's rows of one preset: kinematic closed, physics closed (the figure letters
    generated again on ``be``), physics open."""
    idx = [figs["labels"].index(c) for c in figure_letters if c in figs["labels"]]
    closed = generate(figs["mem"], be, [figs["labels"][i] for i in idx])
    return {
        f"{preset} {KINEMATIC}": figs["kinematic"][idx],
        f"{preset} {backend} closed": closed.observed,
        f"{preset} {backend} open": figs["open"][idx],
    }


def _one_preset(r, ds, be, kin, say) -> tuple[dict, dict]:
    from cernet_cli.model.memory import load_model

    opened, kinematic, figs = [], [], {}
    for s in r.seeds:
        mem = load_model(r.path, seed=s)
        labels = [c for c in mem.classes if c in ds.classes]
        ref = truth_array(ds, labels, mem.steps)
        say(f"{r.preset} seed {s}: open loop on the physics backend, closed loop on {KINEMATIC}")
        g_open = generate(mem, be, labels, closed_loop=False)
        g_kin = generate(mem, kin, labels)
        if g_open.interrupted or g_kin.interrupted:
            raise KeyboardInterrupt
        opened.append(dtw_matrix(g_open.observed, ref))
        kinematic.append(dtw_matrix(g_kin.observed, ref))
        if s == r.seeds[int(np.argmin(r.min_loss))]:
            figs = {"labels": labels, "open": g_open.observed, "kinematic": g_kin.observed, "truth": ref, "mem": mem}
    O, Kd = np.stack(opened), np.stack(kinematic)  # (S, K, 3)
    (om, osd), (km, ksd) = _mean_sd(O), _mean_sd(Kd)
    return {
        "open_mean": om,
        "open_sd": osd,
        "kinematic_mean": km,
        "kinematic_sd": ksd,
        "open_per_letter": O.mean(axis=2),
        "kinematic_per_letter": Kd.mean(axis=2),
        "open_dtw": O.tolist(),
        "kinematic_dtw": Kd.tolist(),
    }, figs


def physics_columns(
    runs, ds, be, table3: dict, per_letter: dict, out: Path, figure_letters: str, say: Callable[[str], None]
) -> dict:
    """The physics columns of Table III (see the module's docstring) and the side-by-side figure
    (``be``: the physics backend, connected)."""
    backend = be.name
    from cernet_cli.robot.loop import session
    from cernet_cli.robot.registry import make_backend

    t0 = time.perf_counter()
    res: dict = {"physics_backend": backend, "kinematic_backend": KINEMATIC, "presets": {}}
    rows = {}
    kin = make_backend(KINEMATIC, {})
    with session(kin):
        for r in runs:
            cols, figs = _one_preset(r, ds, be, kin, say)
            closed = per_letter[r.preset]
            t3 = table3[r.preset]
            robot = K.PAPER_DTW_ROBOT_E1.get(r.preset)
            res["presets"][r.preset] = {
                "name": r.name,
                "n_seeds": len(r.seeds),
                "seeds": r.seeds,
                "n_letters": len(t3["letters"]),
                "epochs": int(max(len(h) for h in r.histories)),
                "physics_closed_mean": t3["mean"],
                "physics_closed_sd": t3["sd"],
                "physics_open_mean": cols["open_mean"],
                "physics_open_sd": cols["open_sd"],
                "kinematic_mean": cols["kinematic_mean"],
                "kinematic_sd": cols["kinematic_sd"],
                "paper_robot_mean": robot[0] * 0.1 if robot else None,
                "paper_robot_sd": robot[1] * 0.1 if robot else None,
                "paper_sim_mean": t3["paper_mean"],
                "paper_sim_sd": t3["paper_sd"],
                "closed_vs_open": closed_vs_open(closed, cols["open_per_letter"]),
                "open_dtw": cols["open_dtw"],
                "kinematic_dtw": cols["kinematic_dtw"],
            }
            if figs:
                idx = [figs["labels"].index(c) for c in figure_letters if c in figs["labels"]]
                rows.update(_figure_rows(figs, be, backend, r.preset, figure_letters))
                res.setdefault("_fig_ref", (figs["truth"][idx], "".join(figs["labels"][i] for i in idx)))
    ref = res.pop("_fig_ref", None)
    if rows and ref is not None:
        from cernet_cli.report.figures import letters_figure

        res["figure"] = letters_figure(
            rows,
            ref[0],
            ref[1],
            out / "letters_physics.png",
            f"{KINEMATIC} (closed loop) beside {backend} (closed and open loop), best seed",
        ).name
    res["wall_s"] = round(time.perf_counter() - t0, 2)
    return res


def physics_report(rep, res: dict, out: Path) -> None:
    """The report's section: Table III with the physics columns beside the kinematic one."""
    from cernet_cli.report.markdown import fmt_p, fmt_pm

    ph = res.get("table3_physics")
    if not ph:
        return
    b = ph["physics_backend"]
    rep.heading(f"Table III on physics ({b}) beside the kinematic simulator ({ph['kinematic_backend']}) (x 1e-1)")
    rep.text(
        f"Same DTW as above. Closed loop = the measured tip of the arm fed back each step; open loop on {b} = "
        "the model's own predictions sent to the arm, the measured path scored. Closed vs open: Mann-Whitney U "
        "on per-letter DTW (mean over axes), n = letters x seeds per side."
    )
    rows = []
    for k, v in ph["presets"].items():
        c = v["closed_vs_open"]
        rows.append(
            [
                f"{k} {v['name']}",
                f"{v['n_seeds']} x {v['epochs']}",
                v["n_letters"],
                fmt_pm(v["kinematic_mean"], v["kinematic_sd"], 10),
                fmt_pm(v["physics_closed_mean"], v["physics_closed_sd"], 10),
                fmt_pm(v["physics_open_mean"], v["physics_open_sd"], 10),
                fmt_pm(v["paper_sim_mean"], v["paper_sim_sd"], 10),
                fmt_pm(v["paper_robot_mean"], v["paper_robot_sd"], 10),
                f"{c['n_closed']} / {c['n_open']}",
                "yes" if c["closed_better"] else "no",
                fmt_p(c["mannwhitney_p"]),
                fmt_p(c["mannwhitney_p_closed_lower"]),
            ]
        )
    rep.table(
        [
            "model",
            "seeds x epochs",
            "letters",
            f"kinematic closed ({ph['kinematic_backend']})",
            f"physics closed ({b})",
            f"physics open ({b})",
            "paper (sim)",
            "paper (robot)",
            "n closed / open",
            "closed better",
            "p (MWU)",
            "p (MWU, closed lower)",
        ],
        rows,
    )
    if "figure" in ph:
        rep.image(
            out / ph["figure"],
            f"letters on {ph['kinematic_backend']} (closed loop) and on {b} (closed, open loop); "
            "blue = training, orange = measured",
        )
