"""studies/action_use.py: the blind agents' sixth action counted, and counted on target, per team."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_env
from teamgail.experiment.config import TrainConfig, resolve
from teamgail.nn.policy import MASK_FILL, StepOut

torch.set_num_threads(1)


class Stubborn(torch.nn.Module):
    """A team policy that always picks one action per class: sighted agents stay, blind ones press their sixth."""

    def __init__(self, spec) -> None:  # type: ignore[no-untyped-def]
        super().__init__()
        self.spec = spec
        self.choice = torch.tensor([5 if c.blind else 4 for c in spec.classes for _ in range(c.count)])

    def initial_state(self, batch: int) -> torch.Tensor:
        return torch.zeros(batch, self.spec.n_agents, 1)

    def step(self, obs, h, reset) -> StepOut:  # type: ignore[no-untyped-def]
        logits = torch.full((h.shape[0], self.spec.n_agents, 6), MASK_FILL)
        logits[:, torch.arange(self.spec.n_agents), self.choice] = 0.0
        return StepOut(logits, h, torch.zeros(h.shape[0], self.spec.n_agents, 1))


def test_a_team_that_only_presses_capture_off_the_prey_is_counted_so(study_script) -> None:
    mod = study_script("action_use")
    cfg = resolve(TrainConfig(env="pcp-5x5", method="ours"))
    policy = Stubborn(build_env(cfg, 1, 0).spec)
    got = mod.action_use(policy, cfg, episodes=6, seed=2, copies=3)
    # Nobody moves and every unit starts on its own cell, so capture is pressed always, never on the prey.
    assert got["special"] == 1.0 and got["on_target"] == 0.0 and got["success"] == 0.0
    assert got["episodes"] == 6 and got["mean_steps"] == 40.0  # pcp-5x5's horizon
    assert got["on_target_at_end_predator"] == 0.0 and got["on_target_at_end_capture"] == 0.0


def test_targets_are_the_prey_cell_or_a_burning_one(study_script) -> None:
    mod = study_script("action_use")
    prey = {"prey": np.array([3, 7])}
    assert mod.on_target(prey, np.array([[3, 4], [7, 7]])).tolist() == [[True, False], [True, True]]
    burning = np.zeros((1, 3, 3), bool)
    burning[0, 1, 2] = True  # cell y·3 + x = 5
    assert mod.on_target({"burning": burning}, np.array([[5, 4]])).tolist() == [[True, False]]


def test_an_env_without_blind_actors_is_refused_in_one_sentence(study_script) -> None:
    mod = study_script("action_use")
    spec = build_env(resolve(TrainConfig(env="pp-5x5", method="ours")), 1, 0).spec
    with pytest.raises(TeamGailError, match="blind capture or action agents"):
        mod.blind_class(spec)
