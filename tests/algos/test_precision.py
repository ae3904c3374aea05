"""``precision``: bfloat16 matmuls under autocast in the minibatch steps; float32 outputs, parameters and Adam."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from teamgail.algos import step as step_mod
from teamgail.algos import train_iteration
from teamgail.algos.ppo import PPOConfig
from teamgail.algos.trainer import Member, Population
from teamgail.data.collect import collect_demonstrations
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.experiment.build import build_run
from teamgail.experiment.config import ImitationConfig, ModelConfig, TrainConfig, resolve, validate
from teamgail.nn.critic import CentralCritic
from teamgail.nn.policy import TeamPolicy
from teamgail.nn.reverse import make_reverse

torch.set_num_threads(1)

# Every loss of a minibatch step: PPO, reconstruction (λ1) through the attention reverse model, online BC (λ2).
TINY = TrainConfig(
    env="pcp-5x5",
    method="ours",
    num_envs=4,
    model=ModelConfig(hidden=8, critic_hidden=8, comm="attention"),
    ppo=PPOConfig(rollout_steps=64, segment_length=2, segments_per_minibatch=4, epochs=1),
    imitation=ImitationConfig(demo_steps=200, bc="online", bc_weight=0.3, bc_segments=4, disc_lr=1e-3),
)
LOSSES = ("policy_loss", "value_loss", "rec_loss", "bc_loss", "approx_kl")


def _iteration(precision: str, functional: bool = False) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
    cfg = resolve(dataclasses.replace(TINY, precision=precision, compile=functional))
    learner, imitation = build_run(cfg, collect_demonstrations(cfg.env, cfg.imitation.demo_steps, 0))
    assert imitation is not None
    stats = train_iteration(learner, **imitation.hooks())
    params = {f"policy.{k}": v.detach().clone() for k, v in learner.policy.state_dict().items()}
    params.update({f"critic.{k}": v.detach().clone() for k, v in learner.critic.state_dict().items()})
    return stats, params


@pytest.mark.parametrize("functional", [False, True])
def test_a_bfloat16_step_is_the_float32_step_to_bfloat16_rounding(
    monkeypatch: pytest.MonkeyPatch, functional: bool
) -> None:
    """functional: the vmapped program that --compile compiles, run uncompiled here; else each member's autograd."""
    monkeypatch.setattr(step_mod, "maybe_compile", lambda fn, enabled, device="cpu": fn)
    f32_stats, f32 = _iteration("float32", functional)
    b16_stats, b16 = _iteration("bfloat16", functional)
    for key in LOSSES:
        assert b16_stats[key] == pytest.approx(f32_stats[key], rel=0.05, abs=1e-4), key
    moved = 0
    for name, p in f32.items():
        assert b16[name].dtype == torch.float32, name  # the parameters stay float32
        torch.testing.assert_close(b16[name], p, rtol=0.0, atol=5e-3, msg=name)
        moved += int(not torch.equal(b16[name], p))
    assert moved > len(f32) // 2  # the matmuls did run in bfloat16: most updates differ from float32's


def test_logits_values_and_predicted_messages_stay_float32_under_autocast() -> None:
    spec = make_env("pcp-5x5", 1, 0).spec
    policy, critic = TeamPolicy(spec, 8, "attention", message_dim=6), CentralCritic(spec, 8)
    obs = {c.name: torch.randn(3, 5, c.count, c.obs_dim) for c in spec.classes}
    reverse = make_reverse("attention", spec, policy.message_dim, 8)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = policy.unroll(obs, policy.initial_state(5), torch.zeros(3, 5, dtype=torch.bool))
        values = critic({k: v[0] for k, v in obs.items()}, torch.zeros(5, spec.n_agents, dtype=torch.long))
        predicted = reverse(out.logits, out.messages)
    assert out.logits.dtype == out.messages.dtype == values.dtype == predicted.dtype == torch.float32
    assert out.h_last.dtype == torch.float32  # the carried GRU state, too


def test_a_precision_is_checked_and_a_population_trains_in_one() -> None:
    with pytest.raises(TeamGailError, match="precision must be one of float32, bfloat16"):
        validate(dataclasses.replace(TINY, precision="float16"))  # type: ignore[arg-type]
    demos = collect_demonstrations(TINY.env, TINY.imitation.demo_steps, 0)
    members = []
    for precision in ("float32", "bfloat16"):
        learner, imitation = build_run(resolve(dataclasses.replace(TINY, precision=precision)), demos)
        assert imitation is not None
        members.append(Member(learner, imitation.hooks()))
    with pytest.raises(TeamGailError, match="one precision, not float32 and bfloat16"):
        Population(members)


def test_the_autocast_names_bfloat16_whatever_the_default_autocast_dtype() -> None:
    # On a GPU autocast defaults to float16; the step must ask for bfloat16 itself, not rely on the CPU's default.
    before = torch.get_autocast_dtype("cpu")
    torch.set_autocast_dtype("cpu", torch.float16)
    try:
        with step_mod.autocast(torch.device("cpu"), "bfloat16"):
            assert torch.get_autocast_dtype("cpu") == torch.bfloat16 and torch.is_autocast_enabled("cpu")
        with step_mod.autocast(torch.device("cpu"), "float32"):
            assert not torch.is_autocast_enabled("cpu")
    finally:
        torch.set_autocast_dtype("cpu", before)
