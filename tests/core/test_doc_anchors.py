"""Code and examples cite measured figures by a stable docs anchor (`docs/results.md#action-proposal`), never by
a section number: every such link names a page that exists and an anchor that page has."""

from __future__ import annotations

import re

from tests.test_docs_links import REPO, anchors

SOURCES = ["hjepa_core", "workers", "examples"]
DOC_LINK = re.compile(r"docs/([\w/-]+\.md)#([\w-]+)")


def cited_anchors() -> list[tuple[str, str, str]]:
    found = []
    for source in SOURCES:
        for path in sorted((REPO / source).rglob("*")):
            if path.suffix in {".py", ".yaml", ".ipynb"}:
                found += [(str(path.relative_to(REPO)), page, anchor)
                          for page, anchor in DOC_LINK.findall(path.read_text())]
    return found


def test_code_cites_figures_by_anchors_that_exist():
    cited = cited_anchors()
    assert cited  # the sources do cite figures this way
    broken = [f"{where}: docs/{page}#{anchor}" for where, page, anchor in cited
              if not (REPO / "docs" / page).exists() or anchor not in anchors(REPO / "docs" / page)]
    assert not broken, broken

