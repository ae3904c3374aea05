"""Runs shared between specs: a trial whose resolved config equals another spec's run points to it.

Figs. 4-6 each have an arm that is Fig. 2's ``ours`` (mixed discriminator, reconstruction on, no
BC: the method's defaults), the same config and seed. A spec that says ``reuse = ["fig2"]`` lets
such a trial stand on that run instead of training it again: its run directory gets its own
``trial.json`` (its label in the figures) and a ``shared.json`` holding the other run's path,
relative, so a moved or cloned results tree still resolves. Everything that reads a run's files
(the sweep, ``teamgail plot``, ``eval``, ``render``) reads them through ``data_dir``.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from teamgail.atomic import write_text
from teamgail.errors import TeamGailError

if TYPE_CHECKING:
    from teamgail.experiment.config import TrainConfig

SHARED_FILE = "shared.json"


def data_dir(run_dir: Path) -> Path:
    """Where ``run_dir``'s run files live: ``run_dir`` itself, or the run its shared.json points to."""
    run_dir = Path(run_dir)
    pointer = run_dir / SHARED_FILE
    if not pointer.exists():
        return run_dir
    try:
        target = json.loads(pointer.read_text())["same_as"]
        if not isinstance(target, str):
            raise TypeError(f"same_as is a {type(target).__name__}, not a path")
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise TeamGailError(
            f"{pointer} is not a valid shared-run file ({err}); delete it to train the trial here."
        ) from None
    source = (run_dir / target).resolve()
    if (source / SHARED_FILE).exists():
        raise TeamGailError(f"{pointer} points to {source}, itself a shared run; point it at the run that trained.")
    if not (source / "config.json").is_file():
        raise TeamGailError(f"{pointer} points to {source}, which holds no run; delete {pointer} to train the trial.")
    return source


def same_config(want: TrainConfig, saved: Path) -> bool:
    """Whether the run config saved at ``saved`` (a config.json) is ``want``, up to how it executes.

    ``compile``, ``torch_threads`` and ``device`` change how fast a run goes, not what it computes, so a spec
    may switch them for runs already started; demonstration paths compare as absolute paths.
    """
    from teamgail.experiment.config import load_config, resolve, to_dict  # lazy: plots read data_dir without torch

    want = resolve(want)
    if want.demos is not None:
        from teamgail.data.merge import absolute_demos

        want = dataclasses.replace(want, demos=absolute_demos(want.demos))
    have = resolve(load_config(saved))
    have = dataclasses.replace(have, compile=want.compile, torch_threads=want.torch_threads, device=want.device)
    return to_dict(have) == to_dict(want)


def find_shared(want: TrainConfig, roots: Sequence[Path]) -> Path | None:
    """The first run (``root/VARIANT/POINT/seedK``, started or finished) under ``roots`` whose config is ``want``."""
    for root in roots:
        for saved in sorted(Path(root).glob("*/*/seed*/config.json")):
            if (saved.parent / SHARED_FILE).exists():
                continue  # a pointer itself: share the run that trained
            try:
                if same_config(want, saved):
                    return saved.parent
            except TeamGailError:
                continue  # an unreadable or outdated config is no match; its own spec reports it
    return None


def link(run_dir: Path, source: Path) -> None:
    """Make ``run_dir`` stand on ``source``'s run (writes ``run_dir/shared.json``, a relative path)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    rel = os.path.relpath(Path(source).resolve(), run_dir.resolve())
    write_text(run_dir / SHARED_FILE, json.dumps({"same_as": rel}, indent=2) + "\n")
