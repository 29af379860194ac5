"""The documentation's text, for the tests that run what it says: README.md (the door) and the
topic pages under docs/ (where the sections moved). One place that knows where a text lives."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"


def page(name: str) -> str:
    """The text of ``README`` (README.md) or of the topic page ``docs/<name>.md``."""
    path = REPO / "README.md" if name == "README" else DOCS / f"{name}.md"
    return path.read_text()


def page_paths() -> list[Path]:
    """README.md and every topic page, README first."""
    return [REPO / "README.md", *sorted(DOCS.glob("*.md"))]


def all_pages() -> str:
    """README.md and every topic page, one after the other."""
    return "\n".join(p.read_text() for p in page_paths())
