"""docs/testing.md's mutation block is what tests/mutation/page.py renders from the stored result, never typed."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _page_module():
    spec = importlib.util.spec_from_file_location("mutation_page", ROOT / "tests" / "mutation" / "page.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["mutation_page"] = module
    spec.loader.exec_module(module)
    return module


def test_testing_doc_equals_what_the_mutation_page_renders() -> None:
    page = _page_module()
    text = (ROOT / "docs" / "testing.md").read_text()
    assert "<!-- mutation -->" in text
    assert page.render(text) == text, "run .venv/bin/python tests/mutation/page.py"


def test_every_equivalent_reason_names_a_stored_survivor() -> None:
    result, equivalents = _page_module().load()
    for module, reasons in equivalents.items():
        keys = {s["key"] for s in result["modules"][module]["survivors"]}
        stale = set(reasons) - keys
        assert not stale, f"{module}: reasons for mutants that no longer survive: {sorted(stale)}"
        assert all(reason.strip() for reason in reasons.values())
    assert json.loads((ROOT / "tests" / "mutation" / "result.json").read_text())["modules"]
