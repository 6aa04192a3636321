"""The generated reference pages are up to date with the code."""
from __future__ import annotations

from pathlib import Path

import pytest

from dropfoot.io.docgen import PAGES
from dropfoot.model.parameters import ALL_TABLES

DOCS = Path(__file__).resolve().parents[2] / "docs"


@pytest.mark.parametrize("filename", sorted(PAGES))
def test_generated_page_matches_code(filename):
    """docs/<page> equals what `dropfoot docs` generates now (regenerate after a change)."""
    assert (DOCS / filename).read_text(encoding="utf-8") == PAGES[filename](), (
        f"docs/{filename} is stale: run `dropfoot docs`")


def test_every_parameter_has_a_source_and_description():
    """Provenance: no default without a source and a description."""
    for table in ALL_TABLES.values():
        for p in table:
            assert p.source.strip() and p.description.strip(), p.name
            assert p.problem(p.default) is None, f"default of {p.name} outside its own range"
