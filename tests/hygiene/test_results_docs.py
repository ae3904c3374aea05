"""The results pages are what `make results` generates from results/, and no page or comment is a logbook."""

from __future__ import annotations

import re
from pathlib import Path

from teamgail.analysis.claims import read_toml, select
from teamgail.analysis.report import Sources, stale_pages

ROOT = Path(__file__).resolve().parents[2]
SOURCES = Sources(ROOT / "results", ROOT / "studies" / "report.toml", ROOT / "studies" / "claims.toml")

# Pages other engineers are rewriting; they join this check once they are done.
LOGBOOK = re.compile(r"\b(sessions?|issues?) #?\d+|\bissue-\d|\bsessions \d+[–-]\d+", re.IGNORECASE)
DATE = re.compile(r"\b20\d\d-\d\d-\d\d\b(?!T)")  # a dated entry; an ISO timestamp example (…T12:00) is a format


def test_the_results_pages_equal_what_the_report_generates() -> None:
    """README.md's and docs/results.md's generated blocks are fresh (markdown only: PNG bytes vary by matplotlib)."""
    stale = stale_pages(SOURCES, ROOT / "docs", ROOT / "README.md")
    assert not stale, f"{', '.join(map(str, stale))} differ from results/; run `make results` and commit"


def test_every_claim_arm_selects_runs() -> None:
    """A typo in a claim's glob would show as 'not run' for ever."""
    for claim in read_toml(SOURCES.claims)["claim"]:
        for arm in claim["arms"]:
            assert select(SOURCES.results, arm["runs"]), f"{claim['text']!r}: {arm['runs']} selects no run"


def _texts() -> list[Path]:
    docs = list((ROOT / "docs").glob("*.md"))
    code = [p for d in ("src", "tests", "studies", "bench", "examples") for p in (ROOT / d).rglob("*.py")]
    specs = list((ROOT / "studies").glob("*.toml"))
    return [ROOT / "README.md", ROOT / "Makefile", *docs, *code, *specs]


def test_no_logbook_in_docs_comments_or_test_names() -> None:
    """Docs describe the project as it is: no numbered sessions, issue numbers or dated diary entries."""
    found = []
    for path in _texts():
        for n, line in enumerate(path.read_text().splitlines(), 1):
            if LOGBOOK.search(line) or (path.suffix == ".md" and DATE.search(line)):
                found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not found, "logbook text:\n" + "\n".join(found)
