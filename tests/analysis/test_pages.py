"""Marked blocks of a page: filled in place, the rest untouched, missing markers refused."""

from __future__ import annotations

import pytest

from teamgail.analysis.pages import fill_marked, marked_names

PAGE = "intro\n<!-- bench:a -->\nold\n<!-- /bench:a -->\nmiddle\n<!-- other -->\nx\n<!-- /other -->\nend\n"


def test_fill_replaces_only_the_named_block_and_is_idempotent() -> None:
    once = fill_marked(PAGE, "bench:a", "new\ntable\n")
    assert once == PAGE.replace("old\n", "new\ntable\n")
    assert fill_marked(once, "bench:a", "new\ntable") == once
    assert marked_names(PAGE, "bench:") == ["bench:a"] and marked_names(PAGE, "") == ["bench:a", "other"]


def test_missing_markers_are_refused() -> None:
    with pytest.raises(ValueError, match="no <!-- bench:b -->"):
        fill_marked(PAGE, "bench:b", "x")
    with pytest.raises(ValueError, match="markers"):
        fill_marked("<!-- c -->\nno end\n", "c", "x")
