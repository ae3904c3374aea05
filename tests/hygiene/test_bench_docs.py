"""docs/performance.md's benchmark tables are the stored outputs of bench/output/, never typed by hand."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_performance_doc_equals_what_bench_update_docs_writes() -> None:
    spec = importlib.util.spec_from_file_location("update_docs", ROOT / "bench" / "update_docs.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["update_docs"] = module
    spec.loader.exec_module(module)
    text = (ROOT / "docs" / "performance.md").read_text()
    assert "<!-- bench:" in text
    assert module.render(text) == text, "run .venv/bin/python bench/update_docs.py"
