"""CentralCritic's values against an agent-by-agent reference: V_i = MLP_c(i)([o_i, (o_j, onehot a_j) for j ≠ i])."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from teamgail.nn import CentralCritic
from teamgail.spaces import AgentClass, TeamSpec

SPEC = TeamSpec("t", (AgentClass("a", 2, 3, None, extra_obs=2), AgentClass("b", 2, 5, None, extra_obs=1)), 5, 20)


def test_values_equal_the_agent_by_agent_reference() -> None:
    gen = torch.Generator().manual_seed(0)
    critic = CentralCritic(SPEC, 8, generator=gen)
    lead = (3, 2)
    obs = {c.name: torch.randn(*lead, c.count, c.obs_dim, generator=gen) for c in SPEC.classes}
    n_actions = [3, 3, 5, 5]
    actions = (torch.rand(*lead, 4, generator=gen) * torch.tensor(n_actions)).long()
    values = critic(obs, actions)
    assert values.shape == (*lead, 4)
    per_agent = [obs["a"][..., 0, :], obs["a"][..., 1, :], obs["b"][..., 0, :], obs["b"][..., 1, :]]
    classes = ["a", "a", "b", "b"]
    for i in range(4):
        parts = [per_agent[i]]
        for j in range(4):
            if j != i:
                parts += [per_agent[j], F.one_hot(actions[..., j], n_actions[j]).float()]
        want = critic.mlps[classes[i]](torch.cat(parts, -1))[..., 0]
        torch.testing.assert_close(values[..., i], want, rtol=1e-5, atol=1e-6)


def test_critic_structure_defaults_and_seeded_init() -> None:
    critic = CentralCritic(SPEC)
    for mlp in critic.mlps.values():  # per class: Linear-ReLU-Linear-ReLU-Linear, 64 wide by default
        assert [type(m).__name__ for m in mlp] == ["Linear", "ReLU", "Linear", "ReLU", "Linear"]
        assert [m.out_features for m in mlp if isinstance(m, torch.nn.Linear)] == [64, 64, 1]
    assert not any("_idx_" in k for k in critic.state_dict())  # the gather table is rebuilt, never loaded
    a = CentralCritic(SPEC, 8, generator=torch.Generator().manual_seed(3))
    b = CentralCritic(SPEC, 8, generator=torch.Generator().manual_seed(3))
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))
