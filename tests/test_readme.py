"""The README stays a page a newcomer reads in five minutes, and what it points at exists.

What it checks: README.md has at most 300 lines; every relative link and image
in it names a file of the repository (and, with ``#anchor``, a heading of that
file, spelled as GitHub spells heading anchors); and each row of its short
results tables (the default profile and `paper-slips`) equals, column by
column, the row of the same rule in the generated end-to-end table of
docs/results.md (which tests/test_rules_numbers.py
keeps equal to the committed measurement). What it does not check: links to
other sites, or that the prose is right.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
RESULTS = ROOT / "docs" / "results.md"
MAX_LINES = 300

#: ``[text](target)`` and ``![alt](target)``; the target ends at a space or ")".
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HTML_SRC = re.compile(r"""<(?:img|a)\b[^>]*\b(?:src|href)="([^"]+)\"""")


def _anchor(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(encoding="utf-8"), flags=re.S)
    return {_anchor(line.lstrip("#")) for line in text.splitlines() if line.startswith("#")}


def _relative_links(text: str) -> list[str]:
    prose = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks hold no links
    targets = LINK.findall(prose) + HTML_SRC.findall(prose)
    return [t for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:", t) and t != "#"]


def _broken(source: Path) -> list[str]:
    broken = []
    for target in _relative_links(source.read_text(encoding="utf-8")):
        name, _, anchor = target.partition("#")
        path = (source.parent / name).resolve() if name else source
        if not path.is_file():
            broken.append(f"{target}: no file {name}")
        elif anchor and path.suffix == ".md" and anchor not in _anchors(path):
            broken.append(f"{target}: no heading #{anchor} in {name or source.name}")
    return broken


def _table(lines: list[str]) -> tuple[list[str], list[list[str]]]:
    """The header and rows of the markdown table that starts at ``lines[0]``."""
    rows = []
    for line in lines:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip().strip("|").split("|")])
    return rows[0], rows[2:]


def _table_after(text: str, marker: str) -> tuple[list[str], list[list[str]]]:
    lines = text[text.index(marker) :].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    return _table(lines[start:])


def test_the_readme_is_at_most_300_lines() -> None:
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_LINES, f"README.md has {lines} lines; move detail into docs/"


def test_every_relative_link_of_the_readme_points_at_a_file() -> None:
    links = _relative_links(README.read_text(encoding="utf-8"))
    assert len(links) >= 10  # the README links to docs/ for everything detailed
    assert _broken(README) == []


def test_a_broken_link_is_found(tmp_path: Path) -> None:
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("# A page\n\n## Its part: `x_y`\n", encoding="utf-8")
    page = tmp_path / "README.md"
    page.write_text(
        "[ok](docs/a.md) [ok](docs/a.md#its-part-x_y) [web](https://example.org/x)\n"
        '[gone](docs/b.md) [no part](docs/a.md#nope) <img src="docs/c.png">\n'
        "```\n[in code](docs/d.md)\n```\n",
        encoding="utf-8",
    )
    assert _broken(page) == [
        "docs/b.md: no file docs/b.md",
        "docs/a.md#nope: no heading #nope in docs/a.md",
        "docs/c.png: no file docs/c.png",
    ]


@pytest.mark.parametrize(
    ("readme_marker", "results_marker"),
    [
        ("## Results, in short", "**end to end**"),
        ("On `paper-slips`", "**end to end, paper-slips**"),
    ],
)
def test_the_short_results_tables_quote_the_generated_ones(
    readme_marker: str, results_marker: str
) -> None:
    header, rows = _table_after(README.read_text(encoding="utf-8"), readme_marker)
    results = RESULTS.read_text(encoding="utf-8")
    block = results[results.index("<!-- rules-numbers:begin -->") :]
    full_header, full_rows = _table_after(block, results_marker)
    by_rule = {row[0]: dict(zip(full_header, row, strict=True)) for row in full_rows}
    assert header[0] == "Rule" and set(header) <= set(full_header), header
    assert 3 <= len(rows) <= 8, "a few rows"
    for row in rows:
        assert row[0] in by_rule, f"{row[0]} is not a rule of docs/results.md's table"
        stale = {h: (c, by_rule[row[0]][h]) for h, c in zip(header, row, strict=True)}
        stale = {h: pair for h, pair in stale.items() if pair[0] != pair[1]}
        assert not stale, f"README row {row[0]} (README, docs/results.md): {stale}"


def test_every_relative_link_of_the_docs_points_at_a_file() -> None:
    # The README sends a newcomer into docs/; the pages there link on.
    broken = {p.name: _broken(p) for p in sorted((ROOT / "docs").glob("*.md"))}
    assert {name: b for name, b in broken.items() if b} == {}
