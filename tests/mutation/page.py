"""docs/testing.md's mutation block, rendered from tests/mutation/result.json and the reasons in equivalent.json.

``python tests/mutation/page.py`` rewrites the block (``make mutation`` does it after each run);
tests/hygiene/test_mutation_page.py checks the page equals what this renders.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PAGE = ROOT / "docs" / "testing.md"
sys.path.insert(0, str(ROOT / "src"))

from teamgail.analysis.pages import fill_marked  # noqa: E402


def load() -> tuple[dict[str, Any], dict[str, dict[str, str]]]:
    """(result.json, equivalent.json): the stored run and the reasons of its equivalent survivors per module."""
    return json.loads((HERE / "result.json").read_text()), json.loads((HERE / "equivalent.json").read_text())


def score(entry: dict[str, Any], equivalent: dict[str, str]) -> tuple[int, int, int]:
    """(killed, equivalent survivors, non-equivalent mutants) of one module's entry."""
    n_eq = sum(s["key"] in equivalent for s in entry["survivors"])
    return entry["killed"], n_eq, entry["mutants"] - n_eq


def _cell(text: str) -> str:
    return "`" + text.replace("|", "\\|").replace("`", "'") + "`" if text else "(line deleted)"


def render_block(result: dict[str, Any], equivalents: dict[str, dict[str, str]]) -> str:
    """The markdown between the ``<!-- mutation -->`` markers."""
    rows = [
        "| module | tests run | mutants | killed | equivalent | score |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    tot = [0, 0, 0, 0]
    for module, entry in result["modules"].items():
        killed, n_eq, real = score(entry, equivalents.get(module, {}))
        tests = ", ".join(t.split("/")[-1] for t in entry["tests"])
        mark = " †" if entry.get("survivors_rerun") else ""
        rows.append(
            f"| {module}{mark} | {tests} | {entry['mutants']} | {killed} | {n_eq} | {100 * killed / real:.1f}% |"
        )
        tot = [tot[0] + entry["mutants"], tot[1] + killed, tot[2] + n_eq, tot[3] + real]
    rows.append(f"| **all** | | {tot[0]} | {tot[1]} | {tot[2]} | **{100 * tot[1] / max(tot[3], 1):.1f}%** |")
    lines = [*rows, ""]
    lines.append("Score: killed / (mutants − equivalent).")
    if any(e.get("survivors_rerun") for e in result["modules"].values()):
        lines.append("† the survivors of the full run were run again after tests were added (`--survivors`).")
    lines.append("")
    lines.append("Surviving mutants, each with why it survives:")
    lines.append("")
    for module, entry in result["modules"].items():
        reasons = equivalents.get(module, {})
        if not entry["survivors"]:
            continue
        lines.append(f"**{module}**")
        lines.append("")
        for s in entry["survivors"]:
            why = f"equivalent: {reasons[s['key']]}" if s["key"] in reasons else "not yet killed"
            lines.append(f"- line {s['line']} ({s['operator']}): {_cell(s['before'])} → {_cell(s['after'])} — {why}")
        lines.append("")
    return "\n".join(lines)


def render(page: str) -> str:
    """``page`` with its mutation block regenerated."""
    return fill_marked(page, "mutation", render_block(*load()))


def write() -> None:
    """Rewrite docs/testing.md's mutation block."""
    PAGE.write_text(render(PAGE.read_text()))


if __name__ == "__main__":
    write()
