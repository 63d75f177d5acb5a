"""docs/glossary.md: every document links it, and it defines the terms the documents use."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
GLOSSARY = REPO / "docs" / "glossary.md"
DOCUMENTS = [REPO / "README.md", REPO / "leaderboard" / "LEADERBOARD.md", REPO / "leaderboard" / "RUNS.md",
             *sorted(p for p in (REPO / "docs").glob("*.md") if p != GLOSSARY)]
TERMS = ("`cpu-converged`", "`+cofe-fv`", "`+cofe`", "`e2e` / `pre`", "`tbd-like`", "`JADE_official`", "`nonego/`",
         "setting", "first chance patience gave", "deterministic", "AVG", "pooled", "fold", "suite", "job key",
         "superseded/", "older code", "revision", "budget", "few")


@pytest.mark.parametrize("path", DOCUMENTS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_document_links_the_glossary(path: Path):
    links = re.findall(r"\]\(([^)#\s]*glossary\.md)\)", path.read_text(encoding="utf-8"))
    assert links, f"{path.name} has no link to docs/glossary.md"
    assert all((path.parent / link).resolve() == GLOSSARY for link in links)


def test_the_glossary_defines_the_terms_the_documents_use():
    defined = [row.split("|")[1].strip() for row in GLOSSARY.read_text(encoding="utf-8").splitlines()
               if row.startswith("| ") and not row.startswith("| term")]
    for term in TERMS:
        assert any(term in name for name in defined), term
