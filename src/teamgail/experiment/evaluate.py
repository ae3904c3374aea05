"""Evaluating a team policy: mean steps per episode (the thesis metric) and success rate over fresh episodes."""

from __future__ import annotations

import numpy as np
import torch

from teamgail.envs.base import BatchedEnv, Obs
from teamgail.experts.base import TeamController
from teamgail.experts.evaluate import EpisodeStats, run_episodes
from teamgail.nn.policy import TeamPolicy


class PolicyController(TeamController):
    """A trained TeamPolicy driven as a team controller (GRU state per copy, zeroed at episode starts)."""

    name = "policy"

    def __init__(self, policy: TeamPolicy, num_envs: int, seed: int, greedy: bool = False) -> None:
        super().__init__(policy.spec, num_envs, np.random.default_rng(seed))
        self.policy, self.greedy = policy, greedy
        self.generator = torch.Generator().manual_seed(seed)
        self.h = policy.initial_state(num_envs)
        self.starts = torch.ones(num_envs, dtype=torch.bool)

    def reset(self, idx: np.ndarray) -> None:
        """Copies ``idx`` start a new episode: their GRU state is zeroed at the next step."""
        self.starts[torch.as_tensor(idx, dtype=torch.long)] = True

    @torch.no_grad()
    def act(self, obs: Obs) -> np.ndarray:
        """Sampled (or greedy) joint actions [E, N] for observations {class: [E, N_c, O_c]}."""
        out = self.policy.step({k: torch.from_numpy(v) for k, v in obs.items()}, self.h, self.starts)
        self.h, self.starts = out.h, torch.zeros_like(self.starts)
        if self.greedy:
            return out.logits.argmax(-1).numpy()
        probs = torch.softmax(out.logits, dim=-1).reshape(-1, out.logits.shape[-1])
        return torch.multinomial(probs, 1, generator=self.generator).reshape(out.logits.shape[:-1]).numpy()


def evaluate_policy(
    policy: TeamPolicy, env: BatchedEnv, episodes: int, seed: int, greedy: bool = False
) -> EpisodeStats:
    """Play ``episodes`` fresh episodes on ``env`` (reset with ``seed``); the policy is left unchanged."""
    was_training = policy.training
    policy.eval()
    try:
        ctrl = PolicyController(policy, env.num_envs, seed, greedy)
        return run_episodes(env, ctrl, episodes, seed)
    finally:
        policy.train(was_training)
