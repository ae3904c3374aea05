"""Generated blocks of a markdown page: what lies between ``<!-- NAME -->`` and ``<!-- /NAME -->`` markers."""

from __future__ import annotations

import re


def fill_marked(page: str, name: str, body: str) -> str:
    """``page`` with the block marked ``name`` replaced by ``body``; ValueError when the markers are missing."""
    start, end = f"<!-- {name} -->\n", f"<!-- /{name} -->"
    if start not in page or end not in page.split(start, 1)[1]:
        raise ValueError(f"the page has no {start.strip()} ... {end} markers.")
    head, rest = page.split(start, 1)
    return head + start + body.rstrip("\n") + "\n" + end + rest.split(end, 1)[1]


def marked_names(page: str, prefix: str) -> list[str]:
    """The names of the page's marked blocks that start with ``prefix`` (e.g. ``bench:``), in page order."""
    return re.findall(rf"<!-- ({re.escape(prefix)}[\w.:-]+) -->\n", page)
