"""A small Markdown report writer: headings, text, tables and embedded figures.

Generic on purpose (``cernet evaluate`` uses it, and so can any command that wants to leave a
readable record next to its JSON):

    rep = Report("Evaluation", out_dir="reports/eval")
    rep.heading("Table II")
    rep.table(["preset", "ours", "paper"], [["F", "0.31 ± 0.05", "0.26 ± 0.10"]])
    fig = rep.figure_path("loss.png")          # save a matplotlib figure there
    rep.image(fig, "loss curves")
    rep.write()                                # -> reports/eval/report.md

Figures are linked by paths relative to the report, so the folder can be moved or zipped.
"""

from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path
from typing import Iterable, Sequence


def fmt_pm(mean: float | None, sd: float | None = None, scale: float = 1.0, digits: int = 2) -> str:
    """``mean ± sd`` after multiplying by ``scale`` (e.g. 1e3 to print in units of 1e-3)."""
    if mean is None:
        return "–"
    s = f"{mean * scale:.{digits}f}"
    if sd is not None:
        s += f" ± {sd * scale:.{digits}f}"
    return s


def fmt_p(p: float | None) -> str:
    """A p-value the way papers print it."""
    if p is None:
        return "–"
    return "< 1e-8" if p < 1e-8 else (f"{p:.2e}" if p < 1e-3 else f"{p:.3f}")


def _cell(v) -> str:
    s = "–" if v is None else str(v)
    return s.replace("|", "\\|").replace("\n", " ")


class Report:
    """Builds a Markdown document in memory; :meth:`write` saves it in ``out_dir``."""

    def __init__(self, title: str, out_dir: str | os.PathLike, filename: str = "report.md"):
        self.title = title
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / filename
        self.parts: list[str] = [f"# {title}", ""]
        self.figures: list[Path] = []

    # --- content ------------------------------------------------------------------------------
    def heading(self, text: str, level: int = 2) -> "Report":
        self.parts += [f"{'#' * max(1, min(level, 6))} {text}", ""]
        return self

    def text(self, *paragraphs: str) -> "Report":
        for p in paragraphs:
            self.parts += [p.strip(), ""]
        return self

    def bullets(self, items: Iterable[str]) -> "Report":
        self.parts += [f"- {i}" for i in items] + [""]
        return self

    def code(self, text: str, lang: str = "") -> "Report":
        self.parts += [f"```{lang}", text.rstrip("\n"), "```", ""]
        return self

    def table(self, headers: Sequence[str], rows: Iterable[Sequence], align: str | None = None) -> "Report":
        """A pipe table; ``align`` is one letter per column (l, r or c), default left then right."""
        headers = list(headers)
        rows = [list(r) for r in rows]
        for r in rows:
            if len(r) != len(headers):
                raise ValueError(f"table row has {len(r)} cells for {len(headers)} columns: {r}")
        align = align or ("l" + "r" * (len(headers) - 1))
        rule = {"l": ":---", "r": "---:", "c": ":---:"}
        self.parts.append("| " + " | ".join(_cell(h) for h in headers) + " |")
        self.parts.append("|" + "|".join(rule.get(a, "---") for a in align) + "|")
        for r in rows:
            self.parts.append("| " + " | ".join(_cell(c) for c in r) + " |")
        self.parts.append("")
        return self

    def figure_path(self, name: str) -> Path:
        """Where to save a figure that belongs to this report (the folder is created)."""
        p = self.out_dir / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def image(self, path: str | os.PathLike, caption: str = "", alt: str | None = None) -> "Report":
        """Embed an image (a path written by :meth:`figure_path` or any other file), with a caption
        below it (what it shows, what to look for) and a short ``alt`` text (default: the caption)."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"figure {path} does not exist (save it before embedding it)")
        rel = os.path.relpath(path.resolve(), self.out_dir.resolve())
        self.figures.append(path)
        self.parts += [f"![{caption if alt is None else alt}]({Path(rel).as_posix()})", ""]
        if caption:
            self.parts += [f"*{caption}*", ""]
        return self

    # --- output -------------------------------------------------------------------------------
    def markdown(self) -> str:
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        return "\n".join(self.parts).rstrip() + f"\n\n---\n*written by cernet on {stamp}*\n"

    def write(self) -> Path:
        from cernet_cli.files import write_text

        return write_text(self.path, self.markdown())  # atomic: a full disk leaves the previous report
