"""Config -> objects: the only place that knows every concrete env, network and learner class."""

from __future__ import annotations

import torch

from teamgail.algos.trainer import Learner, make_learner
from teamgail.envs.base import BatchedEnv
from teamgail.envs.comm import DiscreteComm
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.experiment.config import TrainConfig
from teamgail.nn.critic import CentralCritic
from teamgail.nn.policy import TeamPolicy


def build_env(cfg: TrainConfig, num_envs: int, seed: int | None) -> BatchedEnv:
    """The run's batched env (wrapped with the Discrete(26) comm action for the discrete-channel baseline)."""
    env = make_env(cfg.env, num_envs=num_envs, seed=seed)
    return DiscreteComm(env) if cfg.comm_channel == "discrete" else env


def build_policy(cfg: TrainConfig, env: BatchedEnv, generator: torch.Generator) -> TeamPolicy:
    """The team policy; with the discrete channel the agents talk through the env, so the network one is off."""
    comm = "none" if cfg.comm_channel == "discrete" else cfg.model.comm
    assert cfg.model.hidden is not None and comm is not None, "resolve() the config first"
    return TeamPolicy(
        env.spec,
        hidden=cfg.model.hidden,
        comm=comm,
        message_dim=cfg.model.message_dim,
        share_within_class=cfg.model.share_within_class,
        generator=generator,
    )


def build_learner(cfg: TrainConfig) -> Learner:
    """Env, policy, critic and optimiser of a resolved config, all seeded from ``cfg.seed``."""
    if cfg.device != "cpu":
        # The rollout and PPO code keep tensors on the CPU; a GPU path is not implemented yet.
        raise TeamGailError(f"device {cfg.device!r} is not supported yet; use --device cpu.")
    torch.set_num_threads(cfg.torch_threads)
    env = build_env(cfg, cfg.num_envs, cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    policy = build_policy(cfg, env, gen)
    critic = CentralCritic(env.spec, hidden=cfg.model.critic_hidden or cfg.model.hidden or 64, generator=gen)
    return make_learner(env, policy, critic, cfg.ppo, cfg.seed)
