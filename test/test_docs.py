"""The documentation holds together: README.md is a door (short, with the headline table of
docs/results.md as it stands there), and every relative link between README.md and the topic pages
under docs/ lands on a file that exists and, with an anchor, on a heading of that file."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from doc_pages import REPO, page, page_paths

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def _prose(text: str) -> list[str]:
    """The lines outside fenced code blocks."""
    out, fenced = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced:
            out.append(line)
    return out


def anchors(path: Path) -> set[str]:
    """GitHub's anchors of a Markdown file's headings: lower case, punctuation dropped, spaces to
    hyphens, a repeated heading numbered -1, -2, ..."""
    seen: dict[str, int] = {}
    for line in _prose(path.read_text()):
        if m := re.match(r"#{1,6} (.+)", line):
            slug = re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
            n = seen.get(slug, 0)
            seen[slug] = n + 1
            if n:
                seen[f"{slug}-{n}"] = 1
    return set(seen)


def test_anchors_follow_githubs_rule():
    sample = REPO / "README.md"
    have = anchors(sample)
    assert {"quick-start", "results", "transfer-to-your-robot", "bad-input--what-happens"} <= have, have


def test_the_readme_is_a_door():
    lines = page("README").splitlines()
    assert len(lines) <= 300, len(lines)
    for topic in ("systems", "tasks", "method", "results", "graph", "bags", "robot", "multi_host", "bad_input",
                  "development"):
        assert f"](docs/{topic}.md" in page("README"), topic


@pytest.mark.parametrize("path", page_paths(), ids=lambda p: p.relative_to(REPO).as_posix())
def test_every_relative_link_lands(path):
    for line in _prose(path.read_text()):
        for target in LINK.findall(line):
            if re.match(r"[a-z]+:", target):  # https:, mailto:
                continue
            file, _, anchor = target.partition("#")
            dest = (path.parent / file).resolve() if file else path
            assert dest.exists(), f"{path.name}: link {target!r}: no {dest}"
            if anchor:
                assert dest.suffix == ".md" and anchor in anchors(dest), f"{path.name}: link {target!r}: no such heading"


def _table_after(text: str, first_row: str) -> list[str]:
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith(first_row))
    j = i
    while j < len(lines) and lines[j].startswith("|"):
        j += 1
    return lines[i:j]


def test_the_readmes_headline_table_is_the_results_pages():
    """The lead regenerates docs/results.md's tables (`maxdt report`); the README's copy of the first
    one must follow."""
    results = page("results")
    tables = results[results.index("## The tables"):]
    head = "| scenario | default row: episodes to 2·J*"
    assert _table_after(page("README"), head) == _table_after(tables, head)
