"""Hygiene: module size, one-line module docstrings, and imports that point down only (DESIGN.md)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "teamgail"
MODULES = sorted(SRC.rglob("*.py"))

# Layers from bottom to top (DESIGN.md "Imports point down only"): every package and top-level module of
# teamgail is placed (a test checks it), and a module may import its own layer or a lower one.
LAYERS = {
    "__init__": 0,
    "errors": 0,
    "spaces": 0,
    "atomic": 0,
    "progress": 0,
    "seeds": 0,
    "envs": 1,
    "nn": 1,
    "experts": 2,
    "data": 2,
    "discriminators": 2,
    "algos": 3,
    "experiment": 4,
    "analysis": 5,  # DESIGN: experiment ← cli, analysis (analysis reads run files and shared-data paths)
    "showcase": 5,  # the quickstart runs experiments and draws their curves
    "play": 5,  # `teamgail play` serves teams built from experts and trained runs
    "arguments": 5,  # the command line's parsing of train configs
    "cli": 6,
    "__main__": 6,
}
SEPARATE = {("nn", "envs"), ("envs", "nn")}
"""Pairs on one layer that never import each other: the networks see spaces, never a simulator (and back)."""


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.get(parts[1]) if len(parts) > 1 and parts[0] == "teamgail" else None


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    return ".".join(rel.parts)


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_module_has_docstring_and_is_small(path: Path) -> None:
    """Every module states its responsibility in a docstring and stays readable (≤ ~400 lines)."""
    text = path.read_text()
    doc = ast.get_docstring(ast.parse(text))
    assert doc, f"{path} has no module docstring"
    assert len(text.splitlines()) <= 420, f"{path} has {len(text.splitlines())} lines"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_imports_point_down(path: Path) -> None:
    """No layer imports a layer above it; `nn` and `envs` never import each other."""
    name = _module_name(path)
    own = _layer(name)
    assert own is not None, f"{name} is in no layer"
    for imported in _imports(path):
        other = _layer(imported)
        if other is None:
            continue
        assert other <= own, f"{name} (layer {own}) imports {imported} (layer {other})"
        pair = (name.split(".")[1], imported.split(".")[1])
        assert pair not in SEPARATE, f"{name} imports {imported}, but {pair[0]} and {pair[1]} stay apart"


def test_every_module_has_a_layer() -> None:
    """A new package or top-level module is placed in LAYERS, so the import rule covers it."""
    unplaced = sorted(_module_name(p) for p in MODULES if _layer(_module_name(p)) is None)
    assert not unplaced, f"modules in no layer of LAYERS: {unplaced}"


def test_no_pickle_anywhere() -> None:
    """Datasets and checkpoints never go through pickle (they must never execute code)."""
    for path in MODULES:
        imports = _imports(path)
        assert "pickle" not in imports and "dill" not in imports and "cloudpickle" not in imports, path


def test_package_declares_its_types() -> None:
    """PEP 561: ``py.typed`` ships with the package, so users' type checkers read its annotations."""
    assert (SRC / "py.typed").is_file()
    pyproject = (SRC.parents[1] / "pyproject.toml").read_text()
    assert 'teamgail = ["py.typed"]' in pyproject, "py.typed must be listed as package data to reach the wheel"
