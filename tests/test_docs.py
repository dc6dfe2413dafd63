"""README and docs/: every relative link resolves (file and heading), and the README starts with the answer."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^```.*?^```", re.MULTILINE | re.DOTALL)


def links(page: Path) -> list[str]:
    text = FENCE.sub("", page.read_text())  # code blocks hold shell and Python, not links
    return [target for target in LINK.findall(text) if not re.match(r"^[a-z][a-z0-9+.-]*:", target)]


def anchors(page: Path) -> set[str]:
    """GitHub's heading ids: lower case, punctuation dropped, spaces as hyphens."""
    text = FENCE.sub("", page.read_text())
    headings = re.findall(r"^#{1,6}\s+(.+?)\s*$", text, re.MULTILINE)
    return {re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-") for heading in headings}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_resolves(page: Path) -> None:
    broken = []
    for target in links(page):
        path_part, _, anchor = target.partition("#")
        resolved = (page.parent / path_part).resolve() if path_part else page
        if not resolved.exists():
            broken.append(f"{target}: no {resolved.relative_to(REPO) if resolved.is_relative_to(REPO) else resolved}")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            broken.append(f"{target}: no heading #{anchor} in {resolved.name}")
    assert not broken, f"{page.relative_to(REPO)}: " + "; ".join(broken)


def test_the_pages_link_each_other() -> None:
    assert {(REPO / t.partition("#")[0]).resolve() for t in links(REPO / "README.md") if t.startswith("docs/")} >= {
        p.resolve() for p in PAGES[1:]
    }, "a docs page the README does not link to"


def test_the_readme_starts_with_the_answer() -> None:
    text = (REPO / "README.md").read_text()
    lines = text.splitlines()
    assert len(lines) < 200, f"README.md has {len(lines)} lines; reference material belongs in docs/"
    first_screen = "\n".join(lines[:70])
    for what in ("make run", "make test", "](docs/images/demo.jpg)", "curl -s", "Limitations"):
        assert what in first_screen, f"{what!r} is not on the README's first screen"
    screenshot = REPO / "docs" / "images" / "demo.jpg"
    assert screenshot.stat().st_size < 150_000, "keep the screenshot small"
