"""Figures and tables as a reader sees them: footers that fit, one scale, labelled
log axes, small groups drawn as points, captions that match the model, a title that never wraps."""

from __future__ import annotations

import io

import numpy as np
from rich.console import Console

from cernet_cli.report.figures import PANEL, footer, panel_frame


def _fig(width):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.figure(figsize=(width, 2.5))


def test_a_long_footer_wraps_inside_a_narrow_figure():
    import matplotlib.pyplot as plt

    text = "top view, 20 cm per panel; bold = pen on the table, faint = pen up, dot = start"
    for width in (3.4, 12.0):  # a 2-letter `data show`, and a wide one
        fig = _fig(width)
        frac = footer(fig, text)
        fig.canvas.draw()
        t = fig.texts[-1]
        box = t.get_window_extent(fig.canvas.get_renderer())
        assert box.x1 <= fig.bbox.x1 and box.x0 >= 0 and box.y0 >= 0  # nothing cut at the edge
        assert " ".join(t.get_text().split()) == text  # every word kept
        assert 0 < frac and box.height <= frac * fig.bbox.height
        assert (width < 5) == ("\n" in t.get_text())
        plt.close(fig)


def test_letter_panels_share_the_data_show_scale():
    from cernet_cli.data.dataset import load_dataset

    ds = load_dataset("builtin")
    for letters in ("ab", "beklm", None):
        t = ds.trajectories if letters is None else ds.select(letters).trajectories
        assert 2 * panel_frame(t)[2] == PANEL  # 20 cm, whatever the letters
    far = ds.select("b").trajectories + [0.0, 0.3, 0.0]
    assert 2 * panel_frame(np.concatenate([ds.select("b").trajectories, far]))[2] > PANEL  # grows when needed


def test_mse_boxplot_axis_has_labels_under_2e3_and_small_groups_are_points(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from cernet_cli.report import recognition_figures as RF

    seen = {}
    monkeypatch.setattr(plt.Figure, "savefig", lambda self, *a, **k: seen.setdefault("fig", self))
    monkeypatch.setattr(plt, "close", lambda fig=None: None)
    C = np.zeros((11, 3))
    C[:, 0] = 1.0
    C[10] = [0.5, 1.0, 0.0]  # one trial Top-2 correct, none incorrect
    mse = np.r_[np.linspace(6e-4, 1.8e-3, 10), 1.5e-3]
    RF.plot_mse_boxplot(mse, C, np.zeros(11, int), tmp_path / "m.png")
    ax = seen["fig"].axes[0]
    seen["fig"].canvas.draw()
    lo, hi = ax.get_ylim()
    labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text() and lo <= t.get_position()[1] <= hi]
    assert len(labels) >= 2 and "1e-3" in labels, labels
    pts = [ln for ln in ax.lines if ln.get_marker() == "o"]
    assert sorted(len(ln.get_xdata()) for ln in pts) == [1, 10]  # every trial a point, the n = 1 group too
    assert any(t.get_text() == "no trials" for t in ax.texts)  # the empty group says so


def test_perturbation_caption_matches_the_number_of_layers():
    from cernet_cli.experiments.demo import _layers_caption

    one, three = _layers_caption(1), _layers_caption(3)
    assert "one layer" in one and "layers jumping" not in one
    assert "layers jumping" in three


def test_generate_dtw_table_title_fits_on_one_line_at_80_columns():
    from cernet_cli.cli.generate import dtw_table

    for open_loop in (False, True):
        buf = io.StringIO()
        Console(file=buf, width=80).print(
            dtw_table({"per_letter": {"a": 0.0123, "b": 0.02}, "mean": 0.016, "sd": 0.004}, open_loop)
        )
        first, second = buf.getvalue().splitlines()[:2]
        assert "DTW per letter" in first and first.strip().endswith("loop") and second.lstrip().startswith("┏")
        assert "x1e-1" in buf.getvalue()


def test_the_demo_says_what_a_busy_machine_does_to_its_time():
    from cernet_cli.cli.demo import load_note

    assert load_note(0.5, 2) is None and load_note(1.0, 2) is None  # one core free: no note
    note = load_note(4.2, 2)
    assert "load average 4.2 on 2 core(s)" in note and "one free core" in note
