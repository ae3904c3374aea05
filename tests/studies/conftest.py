"""Fixtures of the tests of the study scripts: loading a script of studies/ as a module."""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

STUDIES = Path(__file__).resolve().parents[2] / "studies"


@pytest.fixture
def study_script() -> Callable[[str], ModuleType]:
    """``study_script("final_evals")``: studies/final_evals.py imported (scripts are not a package);
    ``study_script("soak/report")`` imports studies/soak/report.py as ``soak_report``."""

    def load(path: str) -> ModuleType:
        name = path.replace("/", "_")
        spec = importlib.util.spec_from_file_location(name, STUDIES / f"{path}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module  # dataclasses resolve their annotations through the module's entry here
        spec.loader.exec_module(module)
        return module

    return load
