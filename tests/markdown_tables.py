"""A checker of GitHub-flavoured Markdown tables, written from the GFM spec (section 4.10), for
the tests of the reports: every table has a header row, a delimiter row with as many cells,
and body rows with as many cells, cells split on every ``|`` not escaped as ``\\|`` (GFM splits
inside code spans too); a line that starts with ``|`` outside a table is a broken table."""
from __future__ import annotations

import re

_DELIM = re.compile(r"^\s*:?-+:?\s*$")


def cells(line: str) -> list[str]:
    s = line.strip()
    if s.startswith("|"):
        s = s[1:]
    if s.endswith("|") and not s.endswith("\\|"):
        s = s[:-1]
    return [c.strip() for c in re.split(r"(?<!\\)\|", s)]


def tables(text: str) -> list[list[list[str]]]:
    """Every table of ``text`` as rows of cells; AssertionError naming the line when a table
    is malformed or a table-looking line stands outside a table."""
    lines = text.split("\n")
    out = []
    i = 0
    in_code = False
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith("```"):
            in_code = not in_code
            i += 1
            continue
        if in_code or not line.lstrip().startswith("|"):
            i += 1
            continue
        assert i + 1 < len(lines), f"line {i + 1}: a table row with no delimiter row after it: {line!r}"
        head = cells(line)
        delim = cells(lines[i + 1])
        assert all(_DELIM.match(c) for c in delim), f"line {i + 2}: not a delimiter row: {lines[i + 1]!r}"
        assert len(delim) == len(head), f"line {i + 2}: {len(delim)} delimiter cells, header has {len(head)}"
        assert i == 0 or not lines[i - 1].strip() or lines[i - 1].lstrip().startswith("#"), \
            f"line {i + 1}: a table must follow a blank line: {lines[i - 1]!r}"
        rows = [head]
        j = i + 2
        while j < len(lines) and lines[j].strip() and lines[j].lstrip().startswith("|"):
            c = cells(lines[j])
            assert len(c) == len(head), (f"line {j + 1}: {len(c)} cells, the header has {len(head)} "
                                         f"(an unescaped '|'?): {lines[j]!r}")
            rows.append(c)
            j += 1
        out.append(rows)
        i = j
    return out
