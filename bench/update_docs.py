"""Regenerate the benchmark tables of docs/performance.md from the stored outputs in bench/output/.

Run: ``.venv/bin/python bench/update_docs.py [--check]``.

Each ``bench/output/NAME.md`` is a benchmark's output as it printed it, headed by the command that
produced it (``$ command``). docs/performance.md holds ``<!-- bench:NAME -->`` ... ``<!-- /bench:NAME -->``
markers; this script replaces what lies between them with the file, so the tables are never typed by
hand. ``--check`` exits 1 when the docs differ from what it would write.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from teamgail.analysis.pages import fill_marked, marked_names

ROOT = Path(__file__).resolve().parents[1]
OUTPUT = ROOT / "bench" / "output"
DOC = ROOT / "docs" / "performance.md"


def render(text: str) -> str:
    """``text`` with every ``bench:NAME`` block filled from bench/output/NAME.md (a missing file is an error)."""
    for marker in marked_names(text, "bench:"):
        path = OUTPUT / f"{marker.removeprefix('bench:')}.md"
        if not path.is_file():
            raise SystemExit(f"docs/performance.md names bench output {marker!r}, but {path} does not exist.")
        text = fill_marked(text, marker, path.read_text())
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if docs/performance.md is not up to date")
    args = parser.parse_args()
    old = DOC.read_text()
    new = render(old)
    if args.check:
        if new != old:
            print("docs/performance.md differs from bench/output/; run bench/update_docs.py", file=sys.stderr)
            sys.exit(1)
        return
    DOC.write_text(new)


if __name__ == "__main__":
    main()
