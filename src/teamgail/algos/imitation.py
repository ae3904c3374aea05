"""The GAIL glue (thesis Algorithm 1, §4.5): the three ``train_iteration`` hooks built from a discriminator and demos.

- ``reward_fn``: r_i from the *current* discriminator's logits on the fresh rollout, no grad
  (Algorithm 1 line 5; computed before this iteration's discriminator steps, DESIGN step 2);
- ``fit_reward``: the discriminator steps of 128 policy + 128 expert transitions — ``rollout_steps // 128``
  of them (each rollout transition once, DESIGN step 3), or a given count such as one per PPO minibatch;
- with absorbing states (DAC, discriminators/absorbing.py) the reward also gets γ r_a / (1 - γ) at
  terminated steps and the absorbing logit takes one step per discriminator step;
- ``extra_loss``: λ1·L_R on the PPO minibatch's own forward pass (``mb.out`` logits and messages,
  §4.3) + λ2·L_BC on the next demo segment batch (§4.4), added to L_PPO under the one Adam.

``train_iteration`` itself stays generic; an ``Imitation`` only supplies the hooks and keeps the
discriminator, the reverse model, the samplers and their generators, all in ``state_dict``.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from teamgail.algos.bc import bc_log_probs
from teamgail.algos.minibatches import Minibatch
from teamgail.algos.rollout import RolloutBuffer
from teamgail.algos.step import PopulationStep, runs_functional, stack_members
from teamgail.algos.trainer import Hooks
from teamgail.data.samplers import DemoSegments, SegmentSampler, TransitionSampler
from teamgail.discriminators import DiscriminatorTrainer, imitation_reward, steps_per_rollout
from teamgail.discriminators.absorbing import AbsorbingState, absorbing_share
from teamgail.discriminators.history import HistoryTail, with_history
from teamgail.discriminators.rewards import RewardTransform, log_d
from teamgail.errors import TeamGailError
from teamgail.nn.policy import TeamPolicy
from teamgail.nn.reverse import reconstruction_loss


class AuxTerms:
    """λ1·L_R on the PPO minibatch's own forward pass + λ2·L_BC on the next demo segments (an ``ExtraLoss``)."""

    def __init__(
        self,
        reverse: nn.Module | None,
        rec_weight: float,
        bc: SegmentSampler | None,
        bc_weight: float,
        rec_reduction: str = "mean",
    ) -> None:
        self.reverse, self.rec_weight, self.bc, self.bc_weight = reverse, rec_weight, bc, bc_weight
        self.rec_reduction = rec_reduction
        """How L_R reduces the message dimensions (``reconstruction_loss``'s ``reduction``)."""

    def modules(self) -> dict[str, nn.Module]:
        """The reverse model, trained end to end with the policy (thesis §4.3), when λ1 > 0."""
        return {"reverse": self.reverse} if self.rec_weight > 0 and self.reverse is not None else {}

    def batch(self) -> tuple[Tensor, DemoSegments | None]:
        """The weights (λ1, λ2) as data — so population members may differ in them — and, when λ2 > 0, the next
        BC demo segments (with their carried GRU states)."""
        weights = torch.tensor([self.rec_weight, self.bc_weight], dtype=torch.float32)
        return weights, (self.bc.sample() if self.bc_weight > 0 and self.bc is not None else None)

    def loss(
        self, policy: TeamPolicy, modules: nn.ModuleDict, mb: Minibatch, batch: tuple[Tensor, DemoSegments | None]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """λ1·L_R(mb.out) + λ2·L_BC(segments); stats rec_loss, bc_loss and ``_bc_h_last`` (the states to carry)."""
        weights, segments = batch
        loss, stats = torch.zeros(()), {}
        if "reverse" in modules:
            assert mb.out is not None
            rec = reconstruction_loss(modules["reverse"], mb.out.logits, mb.out.messages, reduction=self.rec_reduction)
            loss, stats["rec_loss"] = loss + weights[0] * rec, rec.detach()
        if segments is not None:
            logp, h_last = bc_log_probs(policy, segments)
            bc = -logp.mean()
            loss, stats["bc_loss"], stats["_bc_h_last"] = loss + weights[1] * bc, bc.detach(), h_last.detach()
        return loss, stats

    def advance(self, stats: dict[str, Tensor]) -> None:
        """Carry the BC lanes' GRU states on to their next segments (truncated BPTT over the demos, §4.4)."""
        if "_bc_h_last" in stats and self.bc is not None:
            self.bc.carry(stats["_bc_h_last"])


class DiscriminatorProgram:
    """``DiscriminatorTrainer.step`` as one functional program, compiled and/or on an accelerator: L_D's forward and
    backward and the trainer's own Adam, through the functional step of the PPO update (``PopulationStep``, K = 1,
    no clipping: an infinite norm bound).

    The eager step is ~30 small kernels and three dispatches of Adam per discriminator step, 32 of them per
    easy iteration (192 on the minibatch schedule); compiled, they fuse. Wrap the steps of one iteration
    in ``with program:`` — the parameters and Adam moments live stacked (on ``device``) between entry and exit.
    """

    def __init__(self, trainer: DiscriminatorTrainer, compile: bool, device: str) -> None:
        assert trainer.optimizer is not None, "an untrained discriminator takes no steps"
        # The members of a population have one discriminator each: those of one structure share one program.
        disc = trainer.disc
        loss = trainer.loss  # λ_GP is part of the program: steps with other weights compile their own
        share = ("discriminator", type(disc).__name__, repr(disc), repr(disc.spec), _buffers(disc), loss.grad_penalty)
        self.program = PopulationStep(
            [loss], [trainer.optimizer], math.inf, compile=compile, device=device, share=(*share, device)
        )

    def __enter__(self) -> DiscriminatorProgram:
        self.program.begin()
        return self

    def __exit__(self, *exc: object) -> None:
        self.program.end()

    def __call__(
        self,
        policy_batch: tuple[dict[str, Tensor], Tensor],
        expert_batch: tuple[dict[str, Tensor], Tensor],
        mix: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """One Adam step on L_D for a policy and an expert batch; the same stats as ``DiscriminatorTrainer.step``."""
        stats = self.program(*stack_members([(*policy_batch, *expert_batch, mix)]))
        return {k: v[0] for k, v in stats.items() if k != "grad_norm"}


def _buffers(module: nn.Module) -> tuple[tuple[str, bytes], ...]:
    """A module's buffers by name and value (index tables a forward pass reads), for ``share`` keys."""
    return tuple((name, b.detach().cpu().numpy().tobytes()) for name, b in module.named_buffers())


class Imitation:
    """Discriminator reward, discriminator training and the auxiliary losses of one imitation run."""

    def __init__(
        self,
        policy: TeamPolicy,
        trainer: DiscriminatorTrainer,
        expert: TransitionSampler | None,
        generator: torch.Generator,
        transform: RewardTransform = log_d,
        reverse: nn.Module | None = None,
        rec_weight: float = 0.0,
        bc: SegmentSampler | None = None,
        bc_weight: float = 0.0,
        disc_batch: int = 128,
        absorbing: AbsorbingState | None = None,
        expert_absorbing_share: float = 0.0,
        disc_steps: int | None = None,
        rec_reduction: str = "mean",
        compile: bool = False,
        device: str = "cpu",
        disc_replay: int = 1,
        history: int = 1,
    ) -> None:
        """``expert`` samples demo transitions (None only for an untrained discriminator); ``generator`` shuffles
        the rollout's transitions; ``rec_weight`` λ1 needs ``reverse``; ``bc_weight`` λ2 > 0 needs ``bc``;
        ``absorbing`` turns on absorbing
        states, ``expert_absorbing_share`` being the demos' share of absorbing transitions (``absorbing_share``);
        ``disc_steps`` discriminator steps per iteration (None: ``rollout_steps // disc_batch``); ``compile``,
        ``device``: the discriminator steps as one compiled program and where it runs (``DiscriminatorProgram``);
        ``disc_replay``: rollouts the discriminator's policy side draws from (the fresh one and those before it);
        ``history``: steps each discriminator observation spans (discriminators/history.py; 1: the step alone)."""
        if disc_steps is not None and disc_steps < 1:
            raise TeamGailError(f"disc_steps must be a positive integer, got {disc_steps}.")
        if disc_replay < 1:
            raise TeamGailError(f"disc_replay must be a positive integer, got {disc_replay}.")
        if history < 1:
            raise TeamGailError(f"the discriminator's history must be a positive number of steps, got {history}.")
        if trainer.optimizer is not None and expert is None:
            raise TeamGailError("a trained discriminator needs demonstrations (an expert sampler).")
        if rec_weight < 0 or bc_weight < 0:
            raise TeamGailError(f"the loss weights must be ≥ 0, got λ1 = {rec_weight}, λ2 = {bc_weight}.")
        if rec_weight > 0 and reverse is None:
            raise TeamGailError("reconstruction (λ1 > 0) needs a reverse model.")
        if bc_weight > 0 and bc is None:
            raise TeamGailError("online behavioural cloning (λ2 > 0) needs a demo segment sampler.")
        self.policy, self.trainer, self.expert, self.generator = policy, trainer, expert, generator
        self.transform, self.reverse, self.rec_weight = transform, reverse, rec_weight
        self.bc, self.bc_weight, self.disc_batch, self.disc_steps = bc, bc_weight, disc_batch, disc_steps
        self.absorbing, self.expert_absorbing_share = absorbing, expert_absorbing_share
        self.compile, self.device = compile, device
        self.disc_replay, self.history = disc_replay, history
        self.tail: HistoryTail | None = None
        """The last ``history`` − 1 steps of the latest rollout, which the next one's first steps look back on."""
        self._view: tuple[RolloutBuffer, dict[str, Tensor]] | None = None
        """The latest rollout and its observations as the discriminator sees them (computed once per rollout)."""
        self.replay: list[tuple[dict[str, Tensor], Tensor]] = []
        """The last ``disc_replay`` rollouts' (obs {class: [T, E, N_c, O_c]}, actions [T, E, N]), oldest first (empty
        when ``disc_replay`` is 1: the fresh rollout alone needs no keeping)."""
        self._disc_program: DiscriminatorProgram | None = None
        """Built at the first discriminator step when compiled or off the CPU (the lazy compile happens there)."""
        terms = AuxTerms(reverse, rec_weight, bc, bc_weight, rec_reduction)
        self.terms = terms if rec_weight > 0 or bc_weight > 0 else None
        """λ1·L_R + λ2·L_BC, added to L_PPO in each minibatch step (None when both weights are 0)."""

    def reward_fn(self, buf: RolloutBuffer) -> Tensor:
        """Per-agent rewards [T, E, N] of the rollout from the current discriminator's logits (no grad)."""
        rewards = imitation_reward(self.trainer.disc, self.disc_obs(buf), buf.actions, self.transform)
        if self.absorbing is not None:  # the reward of s_a for ever after each terminated step (DAC)
            rewards = self.absorbing.add_to(rewards, buf.terminated, self.transform)
        return rewards

    def disc_obs(self, buf: RolloutBuffer) -> dict[str, Tensor]:
        """The rollout's observations {class: [T, E, N_c, O'_c]} as the discriminator sees them: ``buf.obs`` itself, or
        with ``history`` k > 1 each joined by its k − 1 before (``with_history``; the tail moves on once per rollout,
        however many times the rollout is asked for)."""
        if self.history == 1:
            return buf.obs
        if self._view is None or self._view[0] is not buf:
            obs, self.tail = with_history(self.policy.spec, self.history, buf.obs, buf.actions, buf.starts, self.tail)
            self._view = (buf, obs)
        return self._view[1]

    def fit_reward(self, buf: RolloutBuffer) -> dict[str, float]:
        """``disc_steps`` (default ``num_steps // disc_batch``: each transition once) discriminator steps on the
        rollout and the demos."""
        policy_side = self._policy_side(buf)
        steps = self.disc_steps or steps_per_rollout(buf.num_steps, self.disc_batch)
        if not runs_functional(self.compile, self.device) or self.trainer.optimizer is None:
            stats = self.trainer.train(policy_side, self.expert, steps, self.disc_batch)
        else:
            if self._disc_program is None:
                self._disc_program = DiscriminatorProgram(self.trainer, self.compile, self.device)
            with self._disc_program as step:
                stats = self.trainer.train(policy_side, self.expert, steps, self.disc_batch, step=step)
        if self.absorbing is not None:
            stats |= self.absorbing.fit(self.expert_absorbing_share, absorbing_share(buf.terminated), steps)
        return stats

    def _policy_side(self, buf: RolloutBuffer) -> TransitionSampler:
        """The discriminator's policy transitions: the fresh rollout's, or with ``disc_replay`` R > 1 those of the
        last R rollouts pooled (off-policy, as DAC's replay buffer; not in the thesis, whose discriminator sees
        the fresh rollout only, Algorithm 1)."""
        if self.disc_replay == 1:
            return TransitionSampler(self.disc_obs(buf), buf.actions, self.generator)
        self.replay = [*self.replay, (self.disc_obs(buf), buf.actions)][-self.disc_replay :]
        obs = {k: torch.cat([o[k].flatten(0, 1) for o, _ in self.replay]) for k in buf.obs}
        return TransitionSampler(obs, torch.cat([a.flatten(0, 1) for _, a in self.replay]), self.generator)

    def _fits(self, tail: dict[str, Any]) -> bool:
        """A saved history tail holds k − 1 steps of this team: obs [k-1, E, N_c, O_c], long actions, bool starts."""
        spec, lag = self.policy.spec, self.history - 1
        if set(tail["obs"]) != {c.name for c in spec.classes} or tail["actions"].dtype != torch.long:
            return False
        shapes = [tuple(tail["obs"][c.name].shape[:1] + tail["obs"][c.name].shape[2:]) for c in spec.classes]
        ok = shapes == [(lag, c.count, c.obs_dim) for c in spec.classes] and tail["starts"].dtype == torch.bool
        return ok and int(tail["actions"].shape[0]) == lag == int(tail["starts"].shape[0])

    def hooks(self) -> Hooks:
        """Keyword arguments for ``train_iteration`` (``extra_loss`` None when λ1 = λ2 = 0)."""
        return {"reward_fn": self.reward_fn, "fit_reward": self.fit_reward, "extra_loss": self.terms}

    def state_dict(self) -> dict[str, Any]:
        """Discriminator, its optimiser, reverse model, samplers and generator (tensors and plain containers)."""
        opt = self.trainer.optimizer
        return {
            "disc": self.trainer.disc.state_dict(),
            "disc_optimizer": None if opt is None else opt.state_dict(),
            "reverse": None if self.reverse is None else self.reverse.state_dict(),
            "expert": None if self.expert is None else self.expert.state_dict(),
            "bc": None if self.bc is None else self.bc.state_dict(),
            "generator": self.generator.get_state(),
            "absorbing": None if self.absorbing is None else self.absorbing.extra_state(),
            "replay": [{"obs": o, "actions": a} for o, a in self.replay],
            "history_tail": None if self.tail is None else self.tail._asdict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict`` into an Imitation built from the same config."""
        parts = (
            ("disc_optimizer", self.trainer.optimizer),
            ("reverse", self.reverse),
            ("expert", self.expert),
            ("bc", self.bc),
        )
        for key, obj in parts:
            if (state[key] is None) != (obj is None):
                raise TeamGailError(f"the saved imitation state {'lacks' if obj is not None else 'has'} {key}.")
        self.trainer.disc.load_state_dict(state["disc"])
        for key, obj in parts:
            if obj is not None:
                obj.load_state_dict(state[key])
        self.generator.set_state(state["generator"])
        saved = state.get("absorbing")  # absent in checkpoints written before absorbing states existed
        if (saved is None) != (self.absorbing is None):
            raise TeamGailError(f"the saved imitation state {'lacks' if saved is None else 'has'} absorbing states.")
        if self.absorbing is not None and saved is not None:
            self.absorbing.load_extra_state(saved)
        replay = state.get("replay", [])  # absent in checkpoints written before the replay existed
        if len(replay) > (0 if self.disc_replay == 1 else self.disc_replay):
            raise TeamGailError(f"the saved imitation state keeps {len(replay)} rollouts, this run {self.disc_replay}.")
        classes = {c.name for c in self.policy.spec.classes}
        if any(set(r["obs"]) != classes or r["actions"].dtype != torch.long for r in replay):
            raise TeamGailError("the saved replay rollouts are not of this run's team.")
        self.replay = [(dict(r["obs"]), r["actions"]) for r in replay]
        tail = state.get("history_tail")  # absent in checkpoints written before the history existed
        if tail is not None and not self._fits(tail):
            raise TeamGailError(f"the saved discriminator history is not of this run's team and {self.history} steps.")
        self.tail = None if tail is None else HistoryTail(dict(tail["obs"]), tail["actions"], tail["starts"])
        self._view = None
