"""Every relative link and image of the README and docs/ names a file that exists."""

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")  # [text](target) and ![alt](target)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_resolve(page):
    broken = []
    for target in LINK.findall(page.read_text()):
        if re.match(r"[a-z]+:", target) or target.startswith("#"):
            continue  # a URL or an anchor of the page itself
        if not (page.parent / target.split("#")[0]).exists():
            broken.append(target)
    assert not broken, f"{page.relative_to(REPO)} links to missing files: {broken}"


def test_the_readme_is_read_in_two_minutes():
    """At most 120 lines, and the paper's claims come right after the quick start: the table of
    what became of them is the first table after the commands."""
    text = (REPO / "README.md").read_text()
    assert len(text.splitlines()) <= 120
    sections = [line for line in text.splitlines() if line.startswith("## ")]
    assert sections.index("## What the benchmark finds") < sections.index("## Where to go next")
    assert "<!-- BEGIN results/paper_claims.md" in text and "<!-- BEGIN results/verdicts.md" not in text
