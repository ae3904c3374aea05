"""The checks a fresh run makes before it writes anything: a refused run leaves no directory, config or demo cache."""

from __future__ import annotations

import dataclasses

from teamgail.algos.compile import check_compiler
from teamgail.data.merge import absolute_demos, load_demo_files
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_env, demo_spec
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.device import check_device


def check_fresh_run(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` (resolved) with its demos path made absolute, once every refusal a run can meet up front has passed.

    Checked: the device, a C++ compiler for ``compile``, the demonstration files against the env, that
    the env builds (a user env's factory runs and its spaces are ones the networks take), and that an
    expert exists to generate demonstrations when they are needed and no file is given.
    """
    check_device(cfg.device)
    if cfg.compile:
        check_compiler()
    if cfg.demos is not None:  # a bad file fails here, before any run directory is written
        load_demo_files(cfg.demos, demo_spec(cfg))
        cfg = dataclasses.replace(cfg, demos=absolute_demos(cfg.demos))  # resumable from any directory
    env = build_env(cfg, 1, cfg.seed)
    close = getattr(env, "close", None)
    if close is not None:
        close()
    if cfg.uses_demos and cfg.demos is None:
        from teamgail.experts.registry import has_expert

        if not has_expert(cfg.env):
            raise TeamGailError(
                f"{cfg.env} has no built-in expert to generate demonstrations from; record them with "
                f"`teamgail demos {cfg.env} --expert package.module:name --out FILE.h5` and pass --demos FILE.h5."
            )
    return cfg
