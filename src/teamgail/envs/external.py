"""A user's PettingZoo ParallelEnv factory as a BatchedEnv: E copies stepped together, in-process or in workers.

The team is read from the env by ``external_team`` (classes by name prefix, flat observation
encoding of ``gymnasium.spaces.flatten``, the rules of what is supported) and the copies are
stepped by ``external_copies``. An episode ends when every agent is terminated or truncated
(PettingZoo's per-agent flags); it counts as terminated only when every agent is terminated,
else as truncated. At ``spec.max_steps`` a still running episode is truncated by this adapter.
Finished copies are reset at once, as in BatchedEnv. Seeding: ``reset(seed)`` spawns one
SeedSequence child per copy, and every episode of copy e starts with ``env.reset(seed=s)``, s
drawn from copy e's own generator, so a run repeats exactly if the env honours its seeds.

Unlike the built-in envs, a foreign simulator's state is not a dict of arrays: ``set_state``
raises (a run on an external env cannot be resumed from its checkpoint; start a new run) and
``state`` holds only the step counters ``t [E]``. ``frame(e)`` is the env's own ``render()``
image, uint8 [H, W, 3], which needs the env built with ``render_mode="rgb_array"``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from teamgail.envs.base import BatchedEnv, Obs, StepResult
from teamgail.envs.external_copies import Copies, Workers
from teamgail.envs.external_team import SUPPORTED, Factory, FlatAgentClass, Team, build, class_of, infer_team
from teamgail.errors import TeamGailError

__all__ = ["SUPPORTED", "ExternalEnv", "Factory", "FlatAgentClass", "Team", "class_of", "infer_team"]


class ExternalEnv(BatchedEnv):
    """E copies of a user's PettingZoo ParallelEnv as a BatchedEnv (see the module docstring for the rules).

    ``workers`` = 0 steps the copies in this process; W > 0 spreads them over W worker processes
    (for slow simulators; the factory must then be importable by name). Call ``close()`` when done
    (workers are also shut down when the env is garbage-collected or the interpreter exits).
    """

    restorable = False  # the simulator's state is not ours to save: a resumed run restarts the episodes

    def __init__(
        self,
        factory: Factory,
        num_envs: int = 1,
        seed: int | None = None,
        env_id: str = "external",
        max_steps: int | None = None,
        classes: Mapping[str, str] | None = None,
        workers: int = 0,
        start_method: str = "spawn",
    ) -> None:
        super().__init__(num_envs, seed)
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
            raise TeamGailError(f"workers must be a non-negative integer, got {workers!r}.")
        probe = build(factory)
        try:
            self.team = infer_team(probe, env_id, max_steps, classes)
        except BaseException:
            probe.close()
            raise
        self.spec = self.team.spec
        self.agent_names = self.team.agent_names
        """The env's own name of each canonical agent (``spec.agent_ids[i]`` is ``agent_names[i]`` in the env)."""
        self.observation_spaces = {a: probe.observation_space(a) for a in self.agent_names}
        """The env's observation space of each agent (by its own name), for ``flatten``."""
        if workers == 0:
            self._copies: Copies | Workers = Copies(factory, self.team, self.num_envs, first=probe)
        else:
            probe.close()
            self._copies = Workers(factory, self.team, self.num_envs, workers, start_method)
        self.state = {}

    # The BatchedEnv hooks assume a state of arrays that teamgail writes; a foreign simulator has none
    # (the discrete comm channel wraps this env through reset/step instead: envs/comm.py StepDiscreteComm).
    def _init_state(self, n: int) -> dict[str, np.ndarray]:
        raise self._no_hooks()

    def _transition(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise self._no_hooks()

    def _observe(self, idx: np.ndarray | None = None) -> Obs:
        raise self._no_hooks()

    def _no_hooks(self) -> TeamGailError:
        return TeamGailError(
            f"{self.spec.env_id} is an external PettingZoo env without teamgail's array state; use its reset() "
            "and step() (wrappers: teamgail.envs.comm.with_discrete_comm)."
        )

    def flatten(self, agent: str, obs: Any) -> np.ndarray:
        """The flat float32 [O] encoding of one observation of ``agent`` (the env's own name)."""
        if agent not in self.observation_spaces:
            raise TeamGailError(f"unknown agent {agent!r}; agents: {', '.join(self.agent_names)}.")
        return np.asarray(spaces.flatten(self.observation_spaces[agent], obs), dtype=np.float32)

    def reset(self, seed: int | None = None) -> Obs:
        """Start an episode in every copy; ``seed`` (else the constructor's) fixes every copy's episode seeds."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        # One SeedSequence child per copy, drawn from the env generator, so a reset with the same seed repeats.
        root = np.random.SeedSequence(int(self.rng.integers(2**63)))
        obs, t = self._copies.reset(root.spawn(self.num_envs))
        self.state = {"t": t}
        return obs

    def step(self, actions: np.ndarray) -> StepResult:
        """Step every copy with joint actions [E, N] (canonical order); finished copies are reset."""
        actions = self._checked(actions)
        out = self._copies.step(actions, self.keep_final_frames)
        self.state = {"t": out.t}
        done = np.flatnonzero(out.terminated | out.truncated)
        if self.keep_final_frames:
            self.final_frames = out.frames  # type: ignore[assignment]  # images, not GridFrames
        final_obs = {k: v[done] for k, v in out.final_obs.items()}
        return StepResult(
            out.obs, out.reward, out.terminated, out.truncated, done, final_obs, out.length[done], out.terminated[done]
        )

    def frame(self, e: int = 0) -> np.ndarray:  # type: ignore[override]
        """Copy e's current image from the env's ``render()``, uint8 [H, W, 3] (needs render_mode 'rgb_array')."""
        if not self.state:
            raise TeamGailError("the env has no state yet; call reset() first.")
        if not 0 <= e < self.num_envs:
            raise TeamGailError(f"copy index {e} is outside [0, {self.num_envs}).")
        return self._copies.render(e)

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Not possible: a foreign simulator's state cannot be written back (a resumed run restarts the episodes)."""
        raise TeamGailError(
            f"{self.spec.env_id} is an external PettingZoo env whose simulator state teamgail cannot restore; "
            "reset() it instead (a resumed run restarts its episodes)."
        )

    def close(self) -> None:
        """Close every copy (and stop the worker processes)."""
        self._copies.close()
