"""Read the interface tables of docs/interface.md (the documented interface the tests hold the code to)."""

from pathlib import Path


def _interface():
    # the checkout's docs/interface.md; the working copies of tests/mutation (build/mutation/<key>/
    # mutants/, build/bugs/<key>/) copy the sources and tests but not docs/, so there it is the one of
    # the checkout they were made from, a few folders up (docs are not mutated: the same text)
    here = Path(__file__).resolve().parent
    for folder in here.parents:
        if (folder / "docs" / "interface.md").is_file():
            return folder / "docs" / "interface.md"
    return here.parent / "docs" / "interface.md"     # missing: table_after names it


INTERFACE = _interface()


def table_after(heading, path=INTERFACE):
    """Rows of the first Markdown table after the line ``heading`` (exact text, '#'s included), as
    dicts keyed by the header cells; backticks around a cell are dropped."""
    lines = path.read_text(encoding="utf-8").splitlines()
    if heading not in lines:
        raise KeyError(f"{path}: no heading {heading!r}")
    rows = []
    for line in lines[lines.index(heading) + 1:]:
        if line.startswith("#"):
            break
        if line.startswith("|"):
            rows.append([c.strip().strip("`") for c in line.strip().strip("|").split("|")])
        elif rows:
            break
    if len(rows) < 3 or set(rows[1]) - {"---"}:
        raise ValueError(f"{path}: no table under {heading!r}")
    header = rows[0]
    for r in rows[2:]:
        if len(r) != len(header):
            raise ValueError(f"{path}: row {r!r} under {heading!r} has {len(r)} cells, the header {len(header)}")
    return [dict(zip(header, r)) for r in rows[2:]]
