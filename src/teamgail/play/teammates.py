"""The agents people do not play: the env's expert heuristic, uniformly random play, or a trained run's policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from teamgail.errors import TeamGailError
from teamgail.experts.base import RandomController, TeamController
from teamgail.spaces import TeamSpec


def make_teammates(teammates: str, spec: TeamSpec, seed: int) -> tuple[TeamController, str]:
    """The team controller for ``teammates`` (``expert``, ``random`` or a run directory) and its name for the record.

    The controller acts for the whole team every step; the page overrides the played agents' actions.
    """
    rng = np.random.default_rng(seed)
    if teammates == "expert":
        from teamgail.experts.registry import make_expert

        ctrl = make_expert(spec.env_id, 1, rng, spec=spec)
        return ctrl, f"expert ({ctrl.name})"
    if teammates == "random":
        return RandomController(spec, 1, rng), "random"
    return _run_teammates(Path(teammates), spec, seed)


def _run_teammates(run_dir: Path, spec: TeamSpec, seed: int) -> tuple[TeamController, str]:
    """A trained run's latest policy as teammates, refused unless the run is of this env and has a checkpoint."""
    from teamgail.experiment.evaluate import PolicyController  # lazy: imports torch
    from teamgail.experiment.replay import load_run_policy
    from teamgail.experiment.shared import data_dir

    if not run_dir.is_dir():
        raise TeamGailError(f"--teammates {run_dir} is neither expert, random nor a run directory.")
    files = data_dir(run_dir)
    if not (files / "checkpoint.pt").is_file():
        raise TeamGailError(
            f"run directory {run_dir} has no checkpoint.pt yet; train it first or pick other teammates."
        )
    policy, cfg = load_run_policy(run_dir)
    if cfg.env != spec.env_id or policy.spec.agent_ids != spec.agent_ids or not _same_spaces(policy.spec, spec):
        raise TeamGailError(
            f"run {run_dir} was trained on {cfg.env} with {cfg.comm_channel} communication; its policy cannot play "
            f"{spec.env_id} here (pick a run of {spec.env_id} with the differentiable channel)."
        )
    policy.eval()
    return PolicyController(policy, 1, seed), f"run {run_dir.resolve()}"


def _same_spaces(a: TeamSpec, b: TeamSpec) -> bool:
    def layout(s: TeamSpec) -> list[tuple[str, int, int]]:
        return [(c.name, c.obs_dim, c.n_actions) for c in s.classes]

    return layout(a) == layout(b)
