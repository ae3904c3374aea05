"""Opt-in ``torch.compile`` of the PPO minibatch step (algos/step.py), the hot path of an update.

An update is bound by per-operation overhead on CPU (docs/performance.md): hundreds of tiny ops per
minibatch. Compiling the whole step — forward, backward, clip and Adam — fuses it into one program,
at the cost of one to a few minutes of compilation per process (seconds once inductor's on-disk
cache holds the programs). The networks themselves are not wrapped, so state dicts and checkpoints
are identical with and without compilation.
"""

from __future__ import annotations

import shutil
import sysconfig
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import torch

from teamgail.errors import TeamGailError

F = TypeVar("F", bound=Callable[..., object])

_COMPILERS = ("c++", "g++", "clang++", "cl")


def has_compiler() -> bool:
    """A C++ compiler is on PATH (so ``compile`` can be switched on)."""
    return any(shutil.which(c) for c in _COMPILERS)


def has_python_headers() -> bool:
    """Python's C headers are installed (``Python.h``; e.g. Debian's ``python3-dev``)."""
    return (Path(sysconfig.get_paths()["include"]) / "Python.h").is_file()


def check_compiler() -> None:
    """Raise a one-sentence TeamGailError when no C++ compiler is on PATH (inductor's CPU backend needs one)."""
    if not has_compiler():
        raise TeamGailError("compile needs a C++ compiler (g++ or clang++) on PATH; install one or run without it.")


def maybe_compile(fn: F, enabled: bool, device: str = "cpu") -> F:
    """``fn`` itself, or ``torch.compile(fn)`` with static shapes (every minibatch has the same shape).

    On the CPU the program gets inductor's C++ wrapper: its kernels and the code that calls them are
    one C++ file, compiled once, instead of one compiler run per kernel (some 70 for the PPO and
    discriminator steps) and a Python wrapper, so a cold start compiles faster (docs/performance.md).
    That file is a Python extension, so it needs Python's C headers; without them the kernels keep
    the Python wrapper.
    """
    if not enabled:
        return fn
    check_compiler()
    cpp_wrapper = torch.device(device).type == "cpu" and has_python_headers()
    options: dict[str, str | int | bool | Callable[..., Any]] | None = {"cpp_wrapper": True} if cpp_wrapper else None
    return torch.compile(fn, dynamic=False, options=options)  # type: ignore[return-value]
