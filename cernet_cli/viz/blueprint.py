"""The default Rerun blueprint: the views a recording opens with.
"""

from __future__ import annotations

from cernet_cli.viz.style import AXES


# --- the default blueprint -----------------------------------------------------------------
def default_blueprint(n_classes: int | None = None):
    """One view that reads like the paper's figures: the arm and the paths in 3-D, x/y/z of the tip
    observed vs predicted over time, the per-layer prediction errors, and the class vector."""
    import rerun.blueprint as rrb
    tip = [rrb.TimeSeriesView(origin=f"tip/{a}", name=f"tip {a} (m): observed vs predicted") for a in AXES]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/", contents="/**", name="arm and tip paths (3-D)"),
                rrb.Horizontal(
                    rrb.BarChartView(origin="class/vector", name="class vector C (now)"),
                    rrb.TextLogView(origin="class/top", name="Top-1 / Top-2, confidence"),
                    column_shares=[3, 2]),
                row_shares=[3, 2]),
            rrb.Vertical(
                *tip,
                rrb.TimeSeriesView(origin="error", contents=["/error/**", "/perturb/**"],
                                   name="prediction error per layer, disturbance"),
                rrb.TimeSeriesView(origin="class", contents=["/class/C", "/class/confidence"],
                                   name="class vector C and past-reconstruction MSE"),
                rrb.TextLogView(origin="log", name="session"),
                row_shares=[2, 2, 2, 2, 2, 1]),
            column_shares=[3, 2]),
        collapse_panels=True,
    )
