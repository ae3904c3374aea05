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
import types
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

    Each call's guards are its tensors' shapes, dtypes and devices only. By default torch.compile
    also checks, before every call, each attribute of the modules and closure the function read
    while it was traced: hundreds of checks, a fixed cost per call that the easy minibatch step,
    itself a millisecond or two, notices (docs/performance.md, "The training engine"). The caller
    vouches that those do not change over the program's life: the step functions here close over
    one loss module and fixed hyperparameters, and take everything that varies (rates, weights,
    masks) as tensors. Their batch's structure is checked by the caller (``PopulationStep``). So
    that no other function's compiled program can match these guards, ``fn`` gets a code object of
    its own (torch.compile keeps its programs per code object, and closures of one function share
    theirs).
    """
    if not enabled:
        return fn
    check_compiler()
    own = types.FunctionType(fn.__code__.replace(), fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    own.__kwdefaults__ = fn.__kwdefaults__
    options: dict[str, Any] = {"guard_filter_fn": torch.compiler.keep_tensor_guards_unsafe}
    if torch.device(device).type == "cpu" and has_python_headers():
        options["cpp_wrapper"] = True
    return torch.compile(own, dynamic=False, options=options)  # type: ignore[return-value]
