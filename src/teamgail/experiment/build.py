"""Config -> objects: the only place that knows every concrete env, network and learner class."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from teamgail.algos.imitation import Imitation
from teamgail.algos.ppo import minibatches_per_epoch
from teamgail.algos.trainer import Hooks, Learner, make_learner
from teamgail.data.dataset import Demonstrations
from teamgail.data.samplers import TransitionSampler, demo_sampler, segment_sampler
from teamgail.discriminators import DiscriminatorTrainer, make_discriminator, make_reward_fn
from teamgail.discriminators.absorbing import AbsorbingState, absorbing_share
from teamgail.discriminators.history import demo_history, history_spec
from teamgail.envs.base import BatchedEnv
from teamgail.envs.comm import VOCAB, comm_spec, with_discrete_comm
from teamgail.envs.registry import make_env
from teamgail.errors import TeamGailError
from teamgail.experiment.config import TrainConfig
from teamgail.experiment.device import check_device
from teamgail.experiment.methods import method_spec
from teamgail.nn.critic import CentralCritic
from teamgail.nn.policy import TeamPolicy
from teamgail.nn.reverse import make_reverse
from teamgail.spaces import TeamSpec

# Independent generator streams of one run seed for the imitation parts (the rl parts keep their own seeding).
_STREAMS = {"reverse": 1, "disc_init": 2, "disc_data": 3, "expert": 4, "bc": 5}


def build_env(cfg: TrainConfig, num_envs: int, seed: int | None) -> BatchedEnv:
    """The run's batched env (wrapped with the Discrete(26) comm action for the discrete-channel baselines)."""
    env = make_env(cfg.env, num_envs=num_envs, seed=seed)
    return with_discrete_comm(env) if cfg.comm_channel == "discrete" else env


def demo_spec(cfg: TrainConfig) -> TeamSpec:
    """The team spec demonstrations are recorded in: the plain env's, also for the discrete-channel runs.

    Those runs see the demos through ``kmeans_comm_demos`` (in ``build_run``), never as stored.
    """
    return make_env(cfg.env, num_envs=1).spec


def run_demos(cfg: TrainConfig, demos: Demonstrations | None) -> Demonstrations | None:
    """The demos as the run's env sees them: with K-means messages in the comm spaces on the discrete channel."""
    if demos is None or cfg.comm_channel != "discrete":
        return demos
    from teamgail.data.kmeans_comm import kmeans_comm_demos  # lazy: imports scikit-learn

    return kmeans_comm_demos(demos, comm_spec(demo_spec(cfg), VOCAB))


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
        channel=cfg.channel,
    )


def stream_generator(seed: int, stream: str) -> torch.Generator:
    """A torch generator for one named part of a run, independent of the others (SeedSequence of (seed, stream))."""
    state = np.random.SeedSequence([seed, _STREAMS[stream]]).generate_state(1, np.uint64)[0]
    return torch.Generator().manual_seed(int(state) >> 1)


def build_reverse(cfg: TrainConfig, policy: TeamPolicy) -> nn.Module | None:
    """The reconstruction model of ``policy``'s messages (size M as the policy decided it) when λ1 > 0
    (imitation methods only), else None."""
    if method_spec(cfg.method).reward == "env" or not cfg.imitation.reconstruction:
        return None
    assert cfg.model.comm is not None, "resolve() the config first"
    hidden, gen = cfg.imitation.reverse_hidden, stream_generator(cfg.seed, "reverse")
    return make_reverse(cfg.model.comm, policy.spec, policy.message_dim, hidden, gen)


def build_run(cfg: TrainConfig, demos: Demonstrations | None = None) -> tuple[Learner, Imitation | None]:
    """The learner and, for the imitation methods and rl with BC, the Imitation supplying its hooks.

    ``demos`` are in ``demo_spec(cfg)`` (validated already); the discrete channel gets them augmented.
    """
    learner, reverse = _learner_and_reverse(cfg)
    if method_spec(cfg.method).reward == "env" and not cfg.uses_demos:
        return learner, None
    return learner, build_imitation(cfg, learner, reverse, run_demos(cfg, demos))


def _learner_and_reverse(cfg: TrainConfig) -> tuple[Learner, nn.Module | None]:
    device = check_device(cfg.device)
    torch.set_num_threads(cfg.torch_threads)
    env = build_env(cfg, cfg.num_envs, cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    policy = build_policy(cfg, env, gen)
    assert cfg.model.critic_hidden is not None, "resolve() the config first"
    critic = CentralCritic(env.spec, hidden=cfg.model.critic_hidden, generator=gen)
    reverse = build_reverse(cfg, policy)
    # The reverse model joins the one Adam (DESIGN "Losses"); the reference never optimised it without BC.
    extra = () if reverse is None else (reverse,)
    learner = make_learner(
        env,
        policy,
        critic,
        cfg.ppo,
        cfg.seed,
        extra_modules=extra,
        compile=cfg.compile,
        device=device,
        horizon=cfg.iterations,
        precision=cfg.precision,
    )
    return learner, reverse


def build_imitation(
    cfg: TrainConfig, learner: Learner, reverse: nn.Module | None, demos: Demonstrations | None
) -> Imitation:
    """Discriminator + trainer, reward transform, samplers over ``demos`` and the loss weights of a resolved config."""
    im, spec, method = cfg.imitation, learner.env.spec, method_spec(cfg.method)
    assert im.bc_segments is not None, "resolve() the config first"
    if cfg.uses_demos and demos is None:
        raise TeamGailError(f"method {cfg.method!r} needs demonstrations.")
    if method.reward == "env":
        # rl + BC keeps an untrained discriminator (lr unused) only so its Imitation and checkpoint look uniform.
        kind, lr = "control", 1.0
    else:
        assert im.discriminator is not None and im.disc_lr is not None, "resolve() the config first"
        kind, lr = (im.discriminator if method.trains_discriminator else "control"), im.disc_lr
    # With a history the discriminator reads k steps per agent (its own, grown observation spec).
    disc_spec = spec if im.disc_history == 1 else history_spec(spec, im.disc_history)
    disc = make_discriminator(kind, disc_spec, im.disc_hidden, stream_generator(cfg.seed, "disc_init"))
    data_gen = stream_generator(cfg.seed, "disc_data")
    trainer = DiscriminatorTrainer(disc, lr, im.grad_penalty, data_gen)
    gail = cfg.uses_demos and method.reward == "discriminator"
    expert = None
    if gail and demos is not None:
        expert_gen = stream_generator(cfg.seed, "expert")
        if im.disc_history == 1:
            expert = demo_sampler(demos, spec, expert_gen)
        else:
            expert = TransitionSampler(*demo_history(demos, spec, im.disc_history), expert_gen)
    bc = None
    if cfg.uses_demos and im.bc != "none":
        assert demos is not None and cfg.model.hidden is not None
        bc_gen = stream_generator(cfg.seed, "bc")
        bc = segment_sampler(demos, spec, cfg.ppo.segment_length, im.bc_segments, cfg.model.hidden, bc_gen)
    absorbing, share = None, 0.0
    if im.absorbing:  # validate() keeps it off for rl
        absorbing = AbsorbingState(spec.n_agents, lr, cfg.ppo.gamma, trainable=trainer.optimizer is not None)
        share = absorbing_share(demos.terminated) if demos is not None and gail else 0.0
    return (EnvRewardBC if method.reward == "env" else Imitation)(
        learner.policy,
        trainer,
        expert,
        data_gen,
        transform=make_reward_fn(im.reward),
        reverse=reverse,
        rec_weight=float(im.reconstruction or 0.0),
        bc=bc,
        bc_weight=cfg.online_bc_weight,
        disc_batch=im.disc_batch,
        absorbing=absorbing,
        expert_absorbing_share=share,
        # The thesis' reading (§4.4): one discriminator step with each PPO minibatch.
        disc_steps=cfg.ppo.epochs * minibatches_per_epoch(cfg.ppo) if im.disc_schedule == "minibatch" else None,
        rec_reduction=im.reconstruction_reduction,
        disc_replay=im.disc_replay,
        history=im.disc_history,
        compile=cfg.compile,
        device=learner.device,
    )


class EnvRewardBC(Imitation):
    """rl with behavioural cloning: the env's reward, no discriminator steps, only the λ2·L_BC loss (fig. 3)."""

    def hooks(self) -> Hooks:
        """Only ``extra_loss`` (None without online BC, e.g. bc pretrain)."""
        return {"reward_fn": None, "fit_reward": None, "extra_loss": self.terms if self.bc_weight > 0 else None}
