"""The documentation stays a product's: a README that fits a front page, no run logs in the
prose (history lives in git and the JSON reports), and no link to a file that is not there."""

import re

import pytest

from data_files import REPO

PAGES = [REPO / "README.md", REPO / "training" / "README.md", *sorted((REPO / "docs").glob("*.md"))]

# Phrases that date a figure or chain it to an earlier run rather than state what holds.
RUN_LOG = [r"\b20\d\d-\d\d-\d\d\b", r"earlier that day", r"that morning", r"hours? before\b",
           r"before this one", r"(an|the) earlier network", r"not rerun since", r"the (model|network) before\b",
           r"\b(first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth)"
           r" run's (model|network)"]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def test_the_readme_is_a_front_page():
    assert len((REPO / "README.md").read_text().splitlines()) <= 150


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_run_logs_in_the_prose(page):
    text = page.read_text()
    found = [(text[:m.start()].count("\n") + 1, m.group(0)) for pattern in RUN_LOG
             for m in re.finditer(pattern, text, re.IGNORECASE)]
    assert not found, f"{page.name}: run-log phrases at lines {found}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_lead_to_files(page):
    missing = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue
        if not (page.parent / target.split("#")[0]).exists():
            missing.append(target)
    assert not missing, f"{page.name} links to missing files: {missing}"
