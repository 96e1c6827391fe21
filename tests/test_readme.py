"""README.md and docs/ are part of the product: their key tables, commands and links stay true."""

import re
from pathlib import Path

import pytest

from tmsbot.schemas.keys import REGISTRY

from support import REPO

THIS_FILE = Path(__file__).resolve()
README = (REPO / "README.md").read_text()
BUS_DOC = (REPO / "docs" / "bus.md").read_text()
DOCS = sorted((REPO / "docs").glob("*.md"))
#: A markdown link or image: ``[text](target)`` / ``![alt](target)``; the target up to a space
#: (a title) or the closing parenthesis.
_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
#: Source files that cite the design page, and the anchors GitHub makes of its headings.
_DESIGN_CITE = re.compile(r"docs/design\.md(?:#([a-z0-9-]+))?")


def _anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lowercase, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(markdown: str) -> set[str]:
    in_code = False
    found = set()
    for line in markdown.splitlines():
        if line.startswith("```"):
            in_code = not in_code
        elif not in_code and (m := re.match(r"^#{1,6}\s+(.*)$", line)):
            found.add(_anchor(m.group(1)))
    return found


def _links(markdown: str) -> list[str]:
    text = re.sub(r"```.*?```", "", markdown, flags=re.S)  # code blocks hold no links
    text = re.sub(r"`[^`\n]*`", "", text)
    return _LINK.findall(text)


def test_every_key_is_in_the_bus_docs_table():
    listed = set(re.findall(r"^\| `([a-z_/<>]+)` \|", BUS_DOC, flags=re.M))
    for name in REGISTRY:
        if name.endswith("/health"):
            assert "<service>/health" in listed
        elif name.endswith("/safety") and name not in listed:
            assert "<service>/safety" in listed, f"docs/bus.md's key table misses {name}"
        else:
            assert name in listed, f"docs/bus.md's key table misses {name}"


def test_every_key_in_the_tables_is_registered():
    for text, where in ((BUS_DOC, "docs/bus.md"), (README, "README.md")):
        for name in re.findall(r"^\| `([a-z_/]+)` \|", text, flags=re.M):
            assert name in REGISTRY, f"{where} lists {name}, which schemas/keys.py does not"


def test_ci_runs_the_readme_test_command():
    assert "make test " in README or "make test\n" in README
    assert "make test" in (REPO / ".ci" / "run").read_text()
    assert "make demo" in README


def test_readme_fits_and_says_first_what_it_is_not():
    assert len(README.encode()) <= 16 * 1024, "README.md is over 16 kB: move text to docs/"
    first_screen = " ".join("\n".join(README.splitlines()[:40]).split())
    assert "not a medical device" in first_screen
    assert "docs/safety.md" in first_screen


@pytest.mark.parametrize(
    "page", [REPO / "README.md", *DOCS], ids=lambda p: str(p.relative_to(REPO))
)
def test_every_relative_link_resolves(page):
    assert DOCS, "docs/ holds no pages"
    for target in _links(page.read_text()):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        path, _, fragment = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        assert resolved.exists(), f"{page.name}: link to {target} finds no file"
        if fragment and resolved.suffix == ".md":
            assert fragment in _anchors(resolved.read_text()), (
                f"{page.name}: link to {target}: no heading makes #{fragment}"
            )


def test_every_citation_of_the_design_page_resolves():
    anchors = _anchors((REPO / "docs" / "design.md").read_text())
    cited = 0
    for folder in ("schemas", "services", "sim", "tests", "deploy"):
        for source in (REPO / folder).rglob("*.py"):
            if source.resolve() == THIS_FILE:
                continue
            text = source.read_text()
            assert "DESIGN.md" not in text, f"{source}: cites DESIGN.md, not docs/design.md"
            for fragment in _DESIGN_CITE.findall(text):
                cited += 1
                assert not fragment or fragment in anchors, (
                    f"{source}: cites docs/design.md#{fragment}; no such section"
                )
    assert cited >= 1, "no source cites docs/design.md"
