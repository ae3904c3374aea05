"""Collecting whole expert episodes from E batched env copies, and assembling episodes into Demonstrations."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from teamgail.data.dataset import DatasetError, DemoMeta, Demonstrations
from teamgail.envs.registry import env_config, make_env
from teamgail.errors import TeamGailError
from teamgail.experts.base import TeamController
from teamgail.spaces import TeamSpec

ControllerFactory = Callable[[TeamSpec, int, np.random.Generator], TeamController]
"""Builds the team controller for (spec, num_envs, rng); any TeamController subclass is one."""


@dataclass(frozen=True)
class Episode:
    """One whole episode of the team, stacked per class (L steps, N agents in canonical order)."""

    obs: dict[str, np.ndarray]
    """``{class: float32 [L, N_c, O_c]}``: the observation each action was taken from."""
    actions: np.ndarray
    """int64 [L, N] joint actions."""
    rewards: np.ndarray
    """float32 [L, N] rewards received after each step."""
    final_obs: dict[str, np.ndarray]
    """``{class: float32 [N_c, O_c]}``: the observation after the last step."""
    terminated: bool
    """True when the episode reached a terminal state; False when it was truncated."""

    @property
    def length(self) -> int:
        """L, the number of steps."""
        return int(self.actions.shape[0])


def demonstrations_from_episodes(episodes: Sequence[Episode], meta: DemoMeta) -> Demonstrations:
    """Concatenate whole episodes (in the given order) into validated Demonstrations described by ``meta``."""
    if not episodes:
        raise DatasetError("no episodes were given.")
    members: dict[str, list[str]] = {}
    for a, c in zip(meta.agent_ids, meta.agent_classes):
        members.setdefault(c, []).append(a)
    for k, ep in enumerate(episodes):
        for name in ("obs", "final_obs"):
            missing = [c for c in members if c not in getattr(ep, name)]
            if missing:
                raise DatasetError(f"episode {k} {name} lacks classes {missing}.")
        if np.asarray(ep.actions).dtype.kind not in "iu":
            raise DatasetError(f"episode {k} has non-integer actions (dtype {np.asarray(ep.actions).dtype}).")
    lengths = np.array([np.asarray(ep.actions).shape[0] for ep in episodes], dtype=np.int64)
    try:
        actions = np.concatenate([np.asarray(ep.actions, dtype=np.int64) for ep in episodes], axis=0)
        rewards = np.concatenate([np.asarray(ep.rewards, dtype=np.float32) for ep in episodes], axis=0)
        obs = {c: np.concatenate([np.asarray(ep.obs[c], dtype=np.float32) for ep in episodes]) for c in members}
        final = {c: np.stack([np.asarray(ep.final_obs[c], dtype=np.float32) for ep in episodes]) for c in members}
    except ValueError as e:
        raise DatasetError(f"the episodes have inconsistent shapes ({e}).") from None
    n, T = len(meta.agent_ids), int(lengths.sum())
    for what, x in (("actions", actions), ("rewards", rewards)):
        if x.shape != (T, n):
            raise DatasetError(f"episode {what} stack to shape {list(x.shape)}, expected [{T}, {n}].")
    for c, ids in members.items():
        if obs[c].ndim != 3 or obs[c].shape[:2] != (T, len(ids)) or final[c].shape[:2] != (len(episodes), len(ids)):
            raise DatasetError(f"observations of class {c!r} do not have shape [L, {len(ids)}, O] per episode.")
    ends = np.cumsum(lengths) - 1
    terminated = np.zeros(T, dtype=bool)
    truncated = np.zeros(T, dtype=bool)
    success = np.array([bool(ep.terminated) for ep in episodes])
    terminated[ends[success]] = True
    truncated[ends[~success]] = True
    col = {a: i for i, a in enumerate(meta.agent_ids)}
    return Demonstrations(
        obs={a: np.ascontiguousarray(obs[c][:, j]) for c, ids in members.items() for j, a in enumerate(ids)},
        actions={a: np.ascontiguousarray(actions[:, col[a]]) for a in meta.agent_ids},
        rewards={a: np.ascontiguousarray(rewards[:, col[a]]) for a in meta.agent_ids},
        episode_starts=np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64),
        episode_lengths=lengths,
        terminated=terminated,
        truncated=truncated,
        final_obs={a: np.ascontiguousarray(final[c][:, j]) for c, ids in members.items() for j, a in enumerate(ids)},
        meta=meta,
    )


def derive_seeds(seed: int) -> tuple[int, np.random.Generator]:
    """The env seed and the controller generator of a collection seed (independent SeedSequence children)."""
    env_ss, ctrl_ss = np.random.SeedSequence(seed).spawn(2)
    return int(env_ss.generate_state(1, np.uint64)[0]), np.random.default_rng(ctrl_ss)


def _default_factory(spec: TeamSpec, num_envs: int, rng: np.random.Generator) -> TeamController:
    try:
        from teamgail.experts.registry import make_expert  # lazy: experts are optional for this module
    except ModuleNotFoundError as e:
        if e.name != "teamgail.experts.registry":
            raise
        raise TeamGailError(
            "no expert heuristics are installed (teamgail.experts.registry); pass a controller."
        ) from None
    return make_expert(spec.env_id, num_envs, rng, spec=spec)


def collect_demonstrations(
    env_id: str,
    steps: int,
    seed: int,
    controller_factory: ControllerFactory | None = None,
    num_envs: int = 16,
    progress: bool = False,
    **env_overrides: Any,
) -> Demonstrations:
    """Run the expert on ``num_envs`` copies and return whole episodes totalling at least ``steps`` transitions.

    Episodes are never trimmed, so the total exceeds ``steps`` by less than one episode. To avoid a
    bias toward short episodes, the set kept depends on start times only: once E·t ≥ ``steps``, every
    episode already running (in any copy) is played to its end, and episodes are kept in order of
    (start step, copy index) until the quota is met. Episodes are stored in that order, so episode e
    < E is the first episode of copy e. ``env_overrides`` replace env config fields (e.g. max_steps).
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise TeamGailError(f"steps must be a positive integer, got {steps!r}.")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TeamGailError(f"seed must be a non-negative integer, got {seed!r}.")
    env_seed, ctrl_rng = derive_seeds(int(seed))
    env = make_env(env_id, num_envs, seed=env_seed, **env_overrides)
    spec = env.spec
    ctrl = (controller_factory or _default_factory)(spec, env.num_envs, ctrl_rng)
    records = _run(env, ctrl, int(steps), env_seed, progress)
    records.sort(key=lambda r: (r[0], r[1]))
    kept: list[Episode] = []
    total = 0
    for _, _, ep in records:
        if total >= steps:
            break
        kept.append(ep)
        total += ep.length
    cfg = dataclasses.asdict(env_config(env_id, **env_overrides))
    meta = DemoMeta.for_spec(
        spec, expert=str(getattr(ctrl, "name", type(ctrl).__name__)), seed=int(seed), env_config=cfg
    )
    return demonstrations_from_episodes(kept, meta)


def _run(env: Any, ctrl: TeamController, steps: int, env_seed: int, progress: bool) -> list[tuple[int, int, Episode]]:
    """The control loop; returns (start step, copy, episode) for every episode that started before the quota."""
    spec: TeamSpec = env.spec
    E, N, H = env.num_envs, spec.n_agents, spec.max_steps
    # Per-copy episode buffers [E, H, ...], written for all copies at once at each copy's own step index.
    buf_obs = {c.name: np.zeros((E, H, c.count, c.obs_dim), np.float32) for c in spec.classes}
    buf_act = np.zeros((E, H, N), np.int64)
    buf_rew = np.zeros((E, H, N), np.float32)
    pos = np.zeros(E, dtype=np.int64)
    start = np.zeros(E, dtype=np.int64)
    counted = np.ones(E, dtype=bool)  # the copy's current episode started before the quota was met
    rows = np.arange(E)
    records: list[tuple[int, int, Episode]] = []
    bar = _progress(steps, progress)
    obs = env.reset(seed=env_seed)
    ctrl.reset(np.arange(E))
    t, seen, quota_met = 0, 0, False
    while not quota_met or counted.any():
        actions = ctrl.act(obs)
        res = env.step(actions)
        for c, buf in buf_obs.items():
            buf[rows, pos] = obs[c]
        buf_act[rows, pos] = actions
        buf_rew[rows, pos] = res.reward
        pos += 1
        t += 1
        if not quota_met:
            seen += E
            quota_met = seen >= steps
            if bar is not None:
                bar.update(min(E, steps - bar.n))
        for j, e in enumerate(res.done_idx):
            if counted[e]:
                L = int(pos[e])
                ep = Episode(
                    obs={c: buf[e, :L].copy() for c, buf in buf_obs.items()},
                    actions=buf_act[e, :L].copy(),
                    rewards=buf_rew[e, :L].copy(),
                    final_obs={c: v[j].copy() for c, v in res.final_obs.items()},
                    terminated=bool(res.terminated[e]),
                )
                records.append((int(start[e]), int(e), ep))
        pos[res.done_idx] = 0
        start[res.done_idx] = t
        counted[res.done_idx] = not quota_met
        ctrl.reset(res.done_idx)
        obs = res.obs
    if bar is not None:
        bar.close()
    return records


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return None
    from teamgail.progress import progress_bar

    return progress_bar(total, "collecting", "step")
