"""Expert heuristics by env id: ``make_expert`` builds the team controller of a setting; Table 2 of the thesis."""

from __future__ import annotations

import importlib
from collections.abc import Callable

import numpy as np

from teamgail.envs.registry import check_env_id, env_ids, make_env
from teamgail.errors import TeamGailError
from teamgail.experts.base import TeamController
from teamgail.spaces import TeamSpec

# Family by id prefix -> (module, class). Imported lazily so that a family whose file is missing
# (or slow to import) only fails when it is asked for.
FAMILIES: dict[str, tuple[str, str]] = {
    "pp": ("teamgail.experts.predator_prey", "PredatorPreyExpert"),
    "pcp": ("teamgail.experts.predator_capture", "PredatorCaptureExpert"),
    "fc": ("teamgail.experts.fire_commander", "FireCommanderExpert"),
}

THESIS_TABLE2: dict[str, tuple[float, float]] = {
    "pp-5x5": (8.573, 2.175),
    "pp-10x10": (12.221, 3.017),
    "pp-20x20": (24.915, 5.512),
    "pcp-5x5": (9.677, 2.628),
    "pcp-10x10": (14.763, 3.858),
    "pcp-20x20": (27.701, 6.617),
    "fc-5x5": (14.439, 8.712),
    "fc-10x10": (16.160, 8.247),
    "fc-20x20": (24.213, 13.721),
}
"""Thesis Appendix B Table 2: expert episode length (mean, std) per env id."""
TABLE2_MEAN_TOLERANCE = 0.05
"""How far an expert's mean episode length may lie from Table 2's, as a fraction of it."""
TABLE2_STD_TOLERANCE = 0.20
"""How far its standard deviation may lie from Table 2's, as a fraction of it."""


def table2_verdict(env_id: str, mean: float, std: float) -> str:
    """One line: whether an expert's mean ± std episode length is within the tolerances of Table 2's."""
    t_mean, t_std = THESIS_TABLE2[env_id]
    off_mean, off_std = mean / t_mean - 1, std / t_std - 1
    ok = abs(off_mean) <= TABLE2_MEAN_TOLERANCE and abs(off_std) <= TABLE2_STD_TOLERANCE
    return (
        f"{'matches' if ok else 'does not match'} Table 2 ({t_mean:.3f} ± {t_std:.3f}): mean {100 * off_mean:+.1f}% "
        f"(within ±{100 * TABLE2_MEAN_TOLERANCE:.0f}%: {'yes' if abs(off_mean) <= TABLE2_MEAN_TOLERANCE else 'no'}), "
        f"std {100 * off_std:+.1f}% (within ±{100 * TABLE2_STD_TOLERANCE:.0f}%: "
        f"{'yes' if abs(off_std) <= TABLE2_STD_TOLERANCE else 'no'})"
    )


def _family(env_id: str) -> tuple[str, str]:
    if not has_expert(env_id):
        check_env_id(env_id)  # an id that is not an env at all is named as such
        raise TeamGailError(
            f"{env_id} has no built-in expert (those of {', '.join(expert_names())} are built in); pass --expert "
            "package.module:name naming your TeamController or team function, or train with --demos FILE.h5."
        )
    return FAMILIES[env_id.split("-", 1)[0]]


def has_expert(env_id: str) -> bool:
    """Whether ``env_id`` is a thesis setting with a built-in expert heuristic."""
    return env_id in expert_names()


def expert_names() -> tuple[str, ...]:
    """The env ids that have an expert heuristic (every registered id of a known family)."""
    return tuple(e for e in env_ids() if e.split("-", 1)[0] in FAMILIES)


def expert_factory(
    env_id: str, expert: str | None = None
) -> Callable[[TeamSpec, int, np.random.Generator], TeamController]:
    """``(spec, num_envs, rng) -> controller`` of ``expert`` (``package.module:name``) or of the env's built-in one.

    ``expert`` names a TeamController subclass or a team function ``obs -> actions`` (importing it runs its
    module); without it an env with no built-in expert is refused here, before anything runs.
    """
    if expert is not None:
        from teamgail.data.arrays import controller_factory  # lazy: data imports the experts
        from teamgail.envs.registry import import_object

        return controller_factory(import_object(expert, "--expert"), name=expert)
    _family(env_id)
    return lambda spec, num_envs, rng: make_expert(env_id, num_envs, rng, spec=spec)


def make_expert(env_id: str, num_envs: int, rng: np.random.Generator, spec: TeamSpec | None = None) -> TeamController:
    """The expert team controller of ``env_id`` for E = ``num_envs`` copies.

    ``spec`` is the env's TeamSpec; when None it is read from a fresh single-copy env of ``env_id``.
    """
    module, cls = _family(env_id)
    check_env_id(env_id)
    if spec is None:
        spec = make_env(env_id, 1).spec
    try:
        expert_cls = getattr(importlib.import_module(module), cls)
    except (ImportError, AttributeError) as exc:
        raise TeamGailError(f"the expert for {env_id!r} ({module}.{cls}) is not available: {exc}.") from exc
    return expert_cls(spec, num_envs, rng)
