"""docs/ and the README read as documentation: every page short enough to read, dated by calendar
date or commit rather than by a work period, and every relative link (and its #anchor) resolving."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [ROOT / "README.md", *DOCS]
MAX_LINES = 400
LONGER = {}  # page name -> why it may be longer than MAX_LINES (none is)

ORDINALS = (
    "first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth|thirteenth|fourteenth|fifteenth|sixteenth"
)
WORK_PERIOD = re.compile(
    rf"\b(this|that|the ({ORDINALS}|next|previous|last)( and ({ORDINALS}))?) (sessions?|rounds?|work periods?)\b"
    r"|\b(sessions|rounds|work periods) ago\b",
    re.IGNORECASE,
)
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def _prose(path: Path):
    """(line number, line) of the page outside fenced code blocks."""
    fenced = False
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield i, line


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: its text without markup, lower case, every character that is not
    a letter, a digit, a space, '-' or '_' dropped, spaces as hyphens."""
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link: its text
    text = text.replace("`", "").replace("*", "")
    text = "".join(c for c in text.lower() if c.isalnum() or c in " -_")
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading's anchor on the page, duplicates numbered as GitHub numbers them (-1, -2, ...)."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in _prose(path):
        m = HEADING.match(line)
        if not m:
            continue
        base = slug(m.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def broken_links(path: Path) -> list[str]:
    bad = []
    for i, line in _prose(path):
        for target in LINK.findall(re.sub(r"`[^`]*`", "", line)):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):  # https:, mailto:, ...
                continue
            file_part, _, anchor = target.partition("#")
            dest = (path.parent / file_part).resolve() if file_part else path
            where = f"{path.relative_to(ROOT)}:{i}: {target}"
            if not dest.exists():
                bad.append(f"{where} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                bad.append(f"{where} (no such heading)")
    return bad


def test_the_slug_is_githubs():
    assert slug("Measured here: the paper's protocol with 10 seeds × 2,000 epochs, both rules, by `cernet sweep`") == (
        "measured-here-the-papers-protocol-with-10-seeds--2000-epochs-both-rules-by-cernet-sweep"
    )
    assert slug("Does the learning rate or the activation change the ordering? (hierarchy check)") == (
        "does-the-learning-rate-or-the-activation-change-the-ordering-hierarchy-check"
    )
    assert (
        slug("Recognition by synthesis (`--method synthesis`, the default)")
        == "recognition-by-synthesis---method-synthesis-the-default"
    )


def test_a_work_period_is_found_and_a_date_is_not():
    # the phrases the rule refuses, made from their parts (so that this file dates nothing itself)
    periods = ("session", "round", "work period")
    dated = [f"measured in the twelfth {w}" for w in periods] + [f"This {w}'s machine" for w in periods]
    dated += [f"the next {periods[1]} of runs", f"the sixth and seventh {periods[0]}s", f"the default of two {periods[0]}s ago"]
    for text in dated:
        assert WORK_PERIOD.search(text), text
    for fine in ("measured in 4560c52 (2026-12-24)", "a Reachy session can be rehearsed", "the panel named `session`"):
        assert not WORK_PERIOD.search(fine), fine


def test_a_broken_link_is_found(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "other.md").write_text("# A heading\n")
    page.write_text(
        "# Top\n[ok](other.md#a-heading) [self](#top) [web](https://example.com)\n"
        "[gone](missing.md) [bad anchor](other.md#nothing)\n```\n[in code](nowhere.md)\n```\n"
    )
    global ROOT
    saved, ROOT = ROOT, tmp_path
    try:
        bad = broken_links(page)
    finally:
        ROOT = saved
    assert bad == ["page.md:3: missing.md (no such file)", "page.md:3: other.md#nothing (no such heading)"]


@pytest.mark.parametrize("page", DOCS, ids=lambda p: p.name)
def test_every_docs_page_is_at_most_400_lines(page):
    lines = len(page.read_text(encoding="utf-8").splitlines())
    assert lines <= MAX_LINES or page.name in LONGER, f"{page.name}: {lines} lines"


def test_no_passage_is_dated_by_a_work_period():
    bad = [
        f"{p.relative_to(ROOT)}:{i}: {line.strip()[:100]}"
        for p in PAGES
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if WORK_PERIOD.search(line)
    ]
    assert bad == []


def test_every_relative_link_resolves():
    assert [b for p in PAGES for b in broken_links(p)] == []
