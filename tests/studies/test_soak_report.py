"""docs/reliability.md's crash-soak block is what the soak script renders from its stored results, never typed."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[2]


def test_reliability_doc_soak_block_equals_what_the_stored_soak_results_render(
    study_script: Callable[[str], ModuleType],
) -> None:
    module = study_script("soak/report")
    page = (ROOT / "docs" / "reliability.md").read_text()
    data = json.loads((ROOT / "results" / "crash-soak" / "soak.json").read_text())
    assert "<!-- soak -->" in page
    assert module.update_page(page, data) == page, (
        "run .venv/bin/python studies/crash_soak.py --update docs/reliability.md"
    )
