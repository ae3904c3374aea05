"""experiments/learning_figures.py --update: the per-run table of a markdown file is replaced, nothing else."""

from __future__ import annotations

import pytest


def test_replace_table_swaps_only_the_table_with_the_same_header(experiment_script) -> None:
    mod = experiment_script("learning_figures")
    text = "# R\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n| spec | x |\n|---|---|\n| old | 1 |\n| old | 2 |\n\nafter\n"
    new = "| spec | x |\n|---|---|\n| new | 3 |"
    out = mod.replace_table(text, new)
    assert out == "# R\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n| spec | x |\n|---|---|\n| new | 3 |\n\nafter\n"
    assert mod.replace_table("| spec | x |\n|---|---|\n| old | 1 |", new) == new + "\n"  # the table ends the file
    with pytest.raises(SystemExit, match="found 0"):
        mod.replace_table("no table here\n", new)
