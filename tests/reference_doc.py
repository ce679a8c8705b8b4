"""docs/reference.md read as the tests need it: its tables by heading, and the names in them."""

import re

from data_files import REPO

REFERENCE = REPO / "docs" / "reference.md"
HEADER_CELLS = {"option", "parameter", "topic", "key", "module", "executable (pip install)"}


def tables():
    """Heading text -> the rows of the tables under it (cells as written), header rows left out."""
    found, heading = {}, None
    for line in REFERENCE.read_text().splitlines():
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
            found.setdefault(heading, [])
        elif line.startswith("|") and heading is not None and not line.startswith("|---"):
            cells = [cell.strip() for cell in re.split(r"(?<!\\)\|", line)[1:-1]]
            if cells[0] not in HEADER_CELLS:
                found[heading].append(cells)
    return found


def code_names(cell):
    """The names in backticks of a cell, each to its first word: "`--out FILE`" -> ["--out"]."""
    return [name.split()[0] for name in re.findall(r"`([^`]+)`", cell)]


def table_of(prefix):
    """The rows under the one heading that starts with ``prefix``."""
    matches = [rows for heading, rows in tables().items() if heading.startswith(prefix)]
    assert len(matches) == 1, f"docs/reference.md: {len(matches)} headings start with {prefix!r}"
    return matches[0]


def report_keys(report):
    """``report`` ("BENCH.json", ...) -> (every key documented, the optional ones)."""
    keys, optional = set(), set()
    for first, meaning, *_ in table_of(f"{report} "):
        names = code_names(first)
        keys.update(names)
        if meaning.startswith("*optional*"):
            optional.update(names)
    return keys, optional


def check_report_keys(report, written):
    """A report a test has just written holds every key docs/reference.md lists for it (the
    optional ones aside) and no other."""
    keys, optional = report_keys(report)
    assert sorted(set(written) - keys) == [], f"{report}: keys that docs/reference.md does not list"
    assert sorted(keys - optional - set(written)) == [], f"{report}: keys docs/reference.md lists, not written"
