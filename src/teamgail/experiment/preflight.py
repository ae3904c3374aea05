"""The checks a fresh run makes before it writes anything: a refused run leaves no directory, config or demo cache."""

from __future__ import annotations

import dataclasses
from typing import Any

from teamgail.algos.compile import check_compiler
from teamgail.data.merge import absolute_demos, load_demo_files
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_env, demo_spec
from teamgail.experiment.config import TrainConfig, to_dict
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


def saved_config_only(cfg: TrainConfig, flag: str, allowed: tuple[str, ...] = ()) -> None:
    """``train --resume/--config`` run a saved config: any run option given beside it would be lost, so refuse it.

    ``allowed``: options that apply beside the saved config (``iterations`` with --resume raises the budget).
    """

    def flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    # compile and device say how the saved run executes, so they apply beside it.
    given = flat(to_dict(dataclasses.replace(cfg, compile=False, device=TrainConfig.device)))
    default = flat(to_dict(TrainConfig()))
    changed = [k for k, v in given.items() if v != default[k] and k not in allowed]
    if changed:
        option = "--" + changed[0].replace("_", "-")
        also = "".join(f", --{a}" for a in allowed)
        raise TeamGailError(
            f"{flag} runs the saved config, so {option} would be ignored; drop it (--compile, --device{also} apply)."
        )
