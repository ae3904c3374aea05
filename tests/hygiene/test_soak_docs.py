"""docs/reliability.md's crash-soak block is what the soak script renders from its stored results, never typed."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_reliability_doc_soak_block_equals_what_the_stored_soak_results_render() -> None:
    spec = importlib.util.spec_from_file_location("soak_report", ROOT / "experiments" / "soak" / "report.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["soak_report"] = module
    spec.loader.exec_module(module)
    page = (ROOT / "docs" / "reliability.md").read_text()
    data = json.loads((ROOT / "results" / "crash-soak" / "soak.json").read_text())
    assert "<!-- soak -->" in page
    assert module.update_page(page, data) == page, (
        "run .venv/bin/python experiments/crash_soak.py --update docs/reliability.md"
    )
