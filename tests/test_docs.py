"""Every Markdown table of README.md and docs/ renders as a table (issue 26).

A GitHub-flavoured Markdown table needs a header row and a delimiter row with the same number of
cells; with a mismatch (README's Systems table once had 5 header cells and 6 delimiter cells) the
renderer shows the lines as a paragraph of pipes. Each block of lines that starts with ``|``
(outside fenced code) is checked: header, delimiter and body rows have the same cell count, and
markdown-it-py (CommonMark + the GFM table rule, as GitHub renders) makes a ``<table>`` of it.
"""

import re
from pathlib import Path

import pytest
from markdown_it import MarkdownIt

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
DELIMITER = re.compile(r"^\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?\s*$")


def cells(line):
    """The cells of a table row: split on unescaped ``|`` (GFM splits inside code spans too)."""
    text = line.strip()
    if text.startswith("|"):
        text = text[1:]
    if text.endswith("|") and not text.endswith("\\|"):
        text = text[:-1]
    return re.split(r"(?<!\\)\|", text)


def table_blocks(text):
    """(first line number, lines) of each run of lines starting with ``|`` after a blank line (a
    table cannot interrupt a paragraph, so ``|t - t0|`` continuing one is text), outside fenced code."""
    blocks, current, fence, previous = [], None, None, ""
    for number, line in enumerate(text.splitlines()):
        after, previous = previous, line
        stripped = line.lstrip()
        if fence is None and stripped.startswith(("```", "~~~")):
            fence = stripped[:3]
        elif fence is not None:
            if stripped.startswith(fence):
                fence = None
            continue
        if fence is None and stripped.startswith("|") and (current is not None or not after.strip()
                                                            or after.lstrip().startswith("#")):
            if current is None:
                current = (number, [])
                blocks.append(current)
            current[1].append(line)
        else:
            current = None
    return blocks


def broken_tables(text):
    """Problems of the tables of a Markdown text, one string each (empty: every table renders)."""
    md = MarkdownIt("commonmark").enable("table")
    rendered = {t.map[0] for t in md.parse(text) if t.type == "table_open"}
    problems = []
    for first, lines in table_blocks(text):
        where = f"line {first + 1}"
        if len(lines) < 2 or not DELIMITER.match(lines[1].strip()):
            problems.append(f"{where}: no delimiter row (| --- | --- |) under the header")
            continue
        n = len(cells(lines[0]))
        for k, line in enumerate(lines[1:], start=1):
            if len(cells(line)) != n:
                kind = "the delimiter row" if k == 1 else f"row {k + 1}"
                problems.append(f"{where}: {kind} has {len(cells(line))} cells, the header {n}")
        if first not in rendered:
            problems.append(f"{where}: markdown-it does not render it as a <table>")
    return problems


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_table_renders(path):
    assert broken_tables(path.read_text(encoding="utf-8")) == []


def test_the_check_fails_on_a_broken_table():
    """The README's Systems table as it was (5 header cells, 6 delimiter cells) and a row too long."""
    broken = ("| system | paper | controller | disturbance | thrust delay |\n"
              "|---|---|---|---|---|---|\n"
              "| `bcfaa_svd` | Figs. 5-7 | BCFAA | SVD | 15 s |\n")
    problems = broken_tables(broken)
    assert "line 1: the delimiter row has 6 cells, the header 5" in problems
    assert "line 1: markdown-it does not render it as a <table>" in problems
    assert broken_tables("| a | b |\n|---|---|\n| 1 | 2 | 3 |\n") == ["line 1: row 3 has 3 cells, the header 2"]
    assert broken_tables("| a | b |\n| 1 | 2 |\n") == ["line 1: no delimiter row (| --- | --- |) under the header"]
    good = "| a | b \\| c |\n|:---|---:|\n| `x` | 2 |\n\n```\n| not | a table\n```\n"
    assert broken_tables(good) == []
    assert broken_tables("a paragraph with\n|t - t0| <= h in it\n") == []    # not a table: text
