"""The functional update off the CPU, checked here without a GPU: on torch's ``meta`` device (shapes, no data) any
tensor the step makes on the CPU and mixes with the stacked parameters fails, as it would on cuda."""

from __future__ import annotations

import pytest
import torch
from torch.utils._pytree import tree_map

from teamgail.algos.minibatches import minibatch, rollout_segments, to_segments
from teamgail.algos.ppo import PPOConfig, PPOObjective, compute_advantages
from teamgail.algos.rollout import collect_rollout
from teamgail.algos.step import PopulationStep, stack_members
from teamgail.data.collect import collect_demonstrations
from teamgail.discriminators import DiscriminatorLoss
from teamgail.experiment.build import build_run
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig, resolve

META = torch.device("meta")


def _on_meta(step: PopulationStep, batch: tuple) -> dict[str, torch.Tensor]:
    """The step's program on meta tensors (``__call__`` would copy the stats back, which meta tensors cannot)."""
    step.begin()
    params, state = step._stacked  # type: ignore[misc]
    assert params.device == META and all(s.device == META for s in state) and step.held.device == META
    batch = tree_map(lambda x: None if x is None else x.to(META), batch)
    lr, on = torch.tensor([1e-3]).to(META), torch.ones(1, dtype=torch.bool).to(META)
    return step._update.run(params, state, lr, on, step.held, batch)


@pytest.mark.parametrize(("env", "comm", "disc"), [("pcp-5x5", "concat", "mixed"), ("pp-5x5", "attention", "central")])
def test_the_ppo_and_discriminator_programs_make_no_tensor_off_their_device(env: str, comm: str, disc: str) -> None:
    cfg = resolve(
        TrainConfig(
            env=env,
            method="ours",
            num_envs=4,
            model=ModelConfig(hidden=8, critic_hidden=8, comm=comm),  # type: ignore[arg-type]
            ppo=PPOConfig(rollout_steps=64, segment_length=2, segments_per_minibatch=4, epochs=1),
            imitation=ImitationConfig(
                demo_steps=200, bc="online", bc_weight=0.3, bc_segments=4, disc_lr=1e-3, discriminator=disc
            ),
        )
    )
    learner, imitation = build_run(cfg, collect_demonstrations(cfg.env, 200, 0))
    assert imitation is not None and imitation.terms is not None
    buf, _ = collect_rollout(learner.env, learner.policy, learner.carry, 64, learner.generator, 2)
    # PPO: L_PPO + λ1 L_R (the reverse model) + λ2 L_BC (demo segments), backward, clip, Adam.
    objective = PPOObjective(learner.policy, learner.critic, learner.cfg, imitation.terms)
    ppo = PopulationStep([objective], [learner.optimizer], 5.0, device="meta")
    adv, ret = compute_advantages(learner.critic, buf, buf.rewards, learner.cfg)
    mb = minibatch(rollout_segments(buf), to_segments(adv, 2), to_segments(ret, 2), torch.arange(4))
    stats = _on_meta(ppo, (stack_members([mb]), stack_members([imitation.terms.batch()])))
    assert {"policy_loss", "rec_loss", "bc_loss", "grad_norm"} <= stats.keys()
    assert all(v.device == META and v.shape[0] == 1 for v in stats.values())
    # The discriminator: L_D of a policy and an expert batch, its backward and its Adam.
    trainer = imitation.trainer
    assert trainer.optimizer is not None and imitation.expert is not None
    program = PopulationStep([DiscriminatorLoss(trainer.disc)], [trainer.optimizer], float("inf"), device="meta")
    obs = {k: v.reshape(-1, *v.shape[2:])[:8] for k, v in buf.obs.items()}
    actions = buf.actions.reshape(-1, buf.actions.shape[-1])[:8]
    stats = _on_meta(program, stack_members([(obs, actions, *imitation.expert(8))]))
    assert {"disc_loss", "disc_acc_expert", "grad_norm"} <= stats.keys()
    assert all(v.device == META for v in stats.values())
