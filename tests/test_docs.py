"""The README and docs/ held to the code: one screen of README, a page per CLI and per script, no broken links.

The README is the front page (what rslos3d is, the two commands, the CLIs, the results, where to read on); the
depth lives in docs/, indexed by docs/index.md. These tests fail when a CLI or a script under scripts/ is added
without its page, when a page is not reachable from the index, or when a relative link, image or anchor points nowhere.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"
INDEX = DOCS / "index.md"
SHARED = REPO.parent / "shared"
README_MAX_LINES = 250
"""Issue 28: a README of one screen."""

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
"""A Markdown link or image, ``[text](target)`` / ``![alt](target)``; group 1 is the target."""


def _cli_names() -> list[str]:
    """Every CLI: each ``rslos3d/*.py`` run as ``python -m rslos3d.<name>``, and the ``synth`` package."""
    names = [path.stem for path in sorted((REPO / "rslos3d").glob("*.py"))
             if 'if __name__ == "__main__"' in path.read_text()]
    assert (REPO / "rslos3d" / "synth" / "__main__.py").is_file()
    return [*names, "synth"]


def _script_stems() -> list[str]:
    """Every benchmark or experiment: the Python scripts under scripts/ (setup, demo, lint, test are shell)."""
    return [path.stem for path in sorted((REPO / "scripts").glob("*.py"))]


def _pages() -> list[Path]:
    """README.md and every page under docs/."""
    return [README, *sorted(DOCS.rglob("*.md"))]


def _link_targets(page: Path) -> list[str]:
    """The targets of a page's Markdown links and images, outside code blocks and code spans."""
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.S | re.M)
    text = re.sub(r"`[^`\n]*`", "code", text)
    return LINK.findall(text)


def _local_target(page: Path, target: str) -> Path | None:
    """A relative link's file, resolved from the page's folder; None for web links and anchors within the page."""
    path = target.split("#", 1)[0]
    if target.startswith(("http://", "https://", "mailto:")) or not path:
        return None
    return (page.parent / path).resolve()


def _section(text: str, heading: str) -> str:
    """The body of a ``## heading`` section, up to the next ``## `` heading."""
    start = text.index(f"## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start: end if end != -1 else len(text)]


def test_the_readme_is_one_screen():
    lines = README.read_text().count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines, expected <= {README_MAX_LINES}: move the " \
                                      "depth into docs/"


def test_every_cli_has_a_page_linked_from_the_readme_cli_table():
    table = _section(README.read_text(), "Command-line tools")
    names = _cli_names()
    assert len(names) >= 9, names
    for name in names:
        assert (DOCS / "cli" / f"{name}.md").is_file(), f"python -m rslos3d.{name} has no page docs/cli/{name}.md"
        assert f"](docs/cli/{name}.md)" in table, f"README's CLI table does not link docs/cli/{name}.md"


def test_every_script_has_a_benchmark_page_linked_from_the_index():
    index = INDEX.read_text()
    stems = _script_stems()
    assert stems, "no scripts/*.py found"
    for stem in stems:
        assert (DOCS / "benchmarks" / f"{stem}.md").is_file(), f"scripts/{stem}.py has no docs/benchmarks/{stem}.md"
        assert f"](benchmarks/{stem}.md)" in index, f"docs/index.md does not link benchmarks/{stem}.md"


def test_every_relative_link_and_image_resolves():
    broken, skipped = [], []
    for page in _pages():
        for target in _link_targets(page):
            path = _local_target(page, target)
            if path is None:
                continue
            if path.is_relative_to(SHARED) and not SHARED.is_dir() and not os.environ.get("CI"):
                skipped.append(target)  # ../shared is absent on a user's machine; CI has it beside the clone
                continue
            if not path.exists():
                broken.append(f"{page.relative_to(REPO)}: {target}")
    assert not broken, "links to missing files:\n" + "\n".join(broken)
    if skipped:
        pytest.skip(f"{len(skipped)} links into ../shared not checked (../shared not present)")


def test_every_docs_page_is_reachable_from_the_index():
    reached, todo = {INDEX.resolve()}, [INDEX]
    while todo:
        page = todo.pop()
        for target in _link_targets(page):
            path = _local_target(page, target)
            if path is not None and path.suffix == ".md" and path.is_relative_to(DOCS) and path not in reached:
                assert path.is_file(), f"{page.relative_to(REPO)} links a missing page: {target}"
                reached.add(path)
                todo.append(path)
    unreached = [str(page.relative_to(REPO)) for page in DOCS.rglob("*.md") if page.resolve() not in reached]
    assert not unreached, f"docs pages no link from docs/index.md leads to: {sorted(unreached)}"


def _anchors(page: Path) -> set[str]:
    """The anchors of a page's headings as GitHub makes them: lowercased, punctuation but '-' and '_' dropped, spaces
    as '-', a repeated one numbered (``-1``, ``-2``)."""
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.S | re.M)
    anchors: set[str] = set()
    for heading in re.findall(r"^#{1,6} +(.+?) *#* *$", text, flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")
        anchor, n = slug, 0
        while anchor in anchors:
            n += 1
            anchor = f"{slug}-{n}"
        anchors.add(anchor)
    return anchors


def test_every_anchor_names_a_heading_of_its_page():
    broken = []
    for page in _pages():
        for target in _link_targets(page):
            if "#" not in target or target.startswith(("http://", "https://")):
                continue
            path, anchor = target.split("#", 1)
            linked = (page.parent / path).resolve() if path else page
            if linked.suffix == ".md" and linked.is_file() and anchor not in _anchors(linked):
                broken.append(f"{page.relative_to(REPO)}: {target}")
    assert not broken, "links to headings their page does not have:\n" + "\n".join(broken)


def test_the_anchors_are_githubs():
    page = DOCS / "setup.md"
    assert "the-demo-scriptsdemosh" in _anchors(page) and "the-latest-run" in _anchors(page)
