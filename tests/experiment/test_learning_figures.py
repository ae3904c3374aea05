"""experiments/learning_figures.py: --update replaces only the per-run table; SWEEP_FIGURES names what exists."""

from __future__ import annotations

from pathlib import Path

import pytest

from teamgail.experiment.spec import load_spec

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


def test_replace_table_swaps_only_the_table_with_the_same_header(experiment_script) -> None:
    mod = experiment_script("learning_figures")
    text = "# R\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n| spec | x |\n|---|---|\n| old | 1 |\n| old | 2 |\n\nafter\n"
    new = "| spec | x |\n|---|---|\n| new | 3 |"
    out = mod.replace_table(text, new)
    assert out == "# R\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n| spec | x |\n|---|---|\n| new | 3 |\n\nafter\n"
    assert mod.replace_table("| spec | x |\n|---|---|\n| old | 1 |", new) == new + "\n"  # the table ends the file
    with pytest.raises(SystemExit, match="found 0"):
        mod.replace_table("no table here\n", new)


def test_sweep_figures_name_only_existing_specs_envs_and_lines(experiment_script, tmp_path: Path) -> None:
    """A typo in SWEEP_FIGURES would silently drop a panel or a line (they are filtered to what exists)."""
    mod = experiment_script("learning_figures")
    specs = {}
    for path in EXPERIMENTS.glob("*.toml"):
        spec = load_spec(path, results=tmp_path)
        if spec.kind == "train":
            specs[spec.name] = spec
    for figure, (names, envs, lines) in mod.SWEEP_FIGURES.items():
        assert set(names) <= set(specs), figure
        trials = [t for name in names for t in specs[name].trials]
        assert set(envs) <= {t.config.env for t in trials}, figure
        labels = {" ".join([t.variant, *(f"{k}={v}" for k, v in t.point if k != "env")]) for t in trials}
        assert set(lines) <= labels, figure
