"""The README and docs/ link only inside the repository (issue 12).

A clone has no ``/work/shared``, nor anything above its root: every relative link in
README.md and docs/*.md must name a file of the repository, and a ``#heading`` anchor must
name a heading of that file (GitHub's slugs). Paths written as code (```../shared/DESIGN.md```)
are references a reader follows too, so a relative path in a code span must stay inside the
repository as well, and no page may mention /work/shared at all.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]

_FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.MULTILINE | re.DOTALL)
_CODE_SPAN = re.compile(r"(`+)(.+?)\1", re.DOTALL)
_INLINE_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
_REFERENCE_LINK = re.compile(r"^[ ]{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$", re.MULTILINE)
_HEADING = re.compile(r"^[ ]{0,3}(#{1,6})[ \t]+(.+?)[ \t#]*$", re.MULTILINE)
_RELATIVE_PATH_IN_CODE = re.compile(r"(?<![\w/.])((?:\.\./)+[\w.\-/]*)")
_EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.IGNORECASE)  # http:, https:, mailto:, ...
SHARED = "/work/shared"


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: the text as rendered (no markup), lower case,
    punctuation other than ``-`` and ``_`` removed, each space a hyphen."""
    text = _CODE_SPAN.sub(lambda m: m.group(2), heading)
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", text)  # a link's text only
    text = text.strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _without_code_blocks(text: str) -> str:
    return _FENCE.sub("", text)


def heading_anchors(text: str) -> set[str]:
    """Every heading anchor of a Markdown page, with GitHub's -1, -2 suffixes for repeats."""
    anchors: set[str] = set()
    seen: dict[str, int] = {}
    for match in _HEADING.finditer(_without_code_blocks(text)):
        slug = github_slug(match.group(2))
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        anchors.add(slug if count == 0 else f"{slug}-{count}")
    return anchors


def link_targets(text: str) -> list[str]:
    """The targets of inline and reference links, outside code blocks and code spans."""
    prose = _CODE_SPAN.sub("", _without_code_blocks(text))
    return [m.group(1) for m in _INLINE_LINK.finditer(prose)] + [
        m.group(1) for m in _REFERENCE_LINK.finditer(prose)
    ]


def link_problems(page: Path, root: Path) -> list[str]:
    """What is wrong with the links of ``page``, each naming the link; empty if nothing."""
    text = page.read_text(encoding="utf-8")
    problems = []
    if SHARED in text:
        problems.append(f"mentions {SHARED}, which a clone does not have")
    for target in link_targets(text):
        if _EXTERNAL.match(target):
            continue
        if target.startswith("/"):
            problems.append(f"{target}: an absolute path, not a link inside the repository")
            continue
        path_part, _, anchor = target.partition("#")
        resolved = (page.parent / path_part).resolve() if path_part else page.resolve()
        if not resolved.is_relative_to(root):
            problems.append(f"{target}: leaves the repository")
        elif not resolved.is_file():
            problems.append(f"{target}: no such file in the repository")
        elif anchor:
            if resolved.suffix != ".md":
                problems.append(f"{target}: an anchor into a file that is not Markdown")
            elif anchor not in heading_anchors(resolved.read_text(encoding="utf-8")):
                problems.append(f"{target}: {resolved.name} has no heading #{anchor}")
    for span in _CODE_SPAN.finditer(_without_code_blocks(text)):
        for path in _RELATIVE_PATH_IN_CODE.findall(span.group(2)):
            if not (page.parent / path).resolve().is_relative_to(root):
                problems.append(f"`{path}` (in code): a path outside the repository")
    return problems


def test_the_documentation_exists() -> None:
    names = {page.name for page in PAGES}
    assert {"README.md", "interfaces.md", "failsafes.md", "paper-notes.md"} <= names
    index = (REPO / "docs" / "README.md").read_text(encoding="utf-8")
    for page in (REPO / "docs").glob("*.md"):
        if page.name != "README.md":
            assert f"]({page.name})" in index, f"docs/README.md does not list {page.name}"


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(REPO)) for p in PAGES])
def test_every_link_resolves_inside_the_repository(page: Path) -> None:
    assert link_problems(page, REPO) == []


# -- the checker itself ------------------------------------------------------------------


def test_slugs_follow_github() -> None:
    assert github_slug("Time and lockstep") == "time-and-lockstep"
    assert github_slug("13. The prefilter and the t = 5 s peaks") == "13-the-prefilter-and-the-t--5-s-peaks"
    assert github_slug("Control allocation (21)-(33)") == "control-allocation-21-33"
    assert github_slug("`fofro log` and **bold**") == "fofro-log-and-bold"
    assert github_slug("[Link](x.md) text") == "link-text"
    assert heading_anchors("# A\n## A\n```\n# not a heading\n```\n### A\n") == {"a", "a-1", "a-2"}


def test_links_in_code_are_not_links() -> None:
    text = "see [a](a.md) and `[b](b.md)`\n```\n[c](c.md)\n```\n[d]: d.md\n"
    assert link_targets(text) == ["a.md", "d.md"]


def test_the_checker_finds_every_kind_of_bad_link(tmp_path: Path) -> None:
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    (root / "docs" / "other.md").write_text("# Other page\n\n## A section\n")
    (tmp_path / "shared.md").write_text("# Shared\n")
    page = root / "docs" / "page.md"
    page.write_text(
        "# Page\n\n"
        "[ok](other.md) [ok anchor](other.md#a-section) [self](#page) [web](https://mcap.dev)\n"
        "[up](../../shared.md) [abs](/work/shared/DESIGN.md) [gone](missing.md)\n"
        "[bad anchor](other.md#no-such) [self bad](#nope)\n"
        "Contracts are in `../../shared/DESIGN.md`; the readme is `../README.md`.\n"
    )
    (root / "README.md").write_text("# Readme\n")
    problems = link_problems(page, root)
    assert problems == [
        "mentions /work/shared, which a clone does not have",
        "../../shared.md: leaves the repository",
        "/work/shared/DESIGN.md: an absolute path, not a link inside the repository",
        "missing.md: no such file in the repository",
        "other.md#no-such: other.md has no heading #no-such",
        "#nope: page.md has no heading #nope",
        "`../../shared/DESIGN.md` (in code): a path outside the repository",
    ]
