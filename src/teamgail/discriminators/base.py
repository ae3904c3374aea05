"""The discriminator contract, the BCE-with-logits loss and the one trainer shared by every variant (§4.2, Eq. 2).

A discriminator maps a batch of whole-team transitions to one logit per agent, expert high:
``forward(obs {class: [..., N_c, O_c]}, actions long [..., N]) -> logits [..., N]`` in canonical
agent order. Variants (``local``, ``central``, ``mixed``) only assemble their inputs; the loss,
the optimiser and the step loop live here, once.

Loss (DESIGN "Losses", the corrected form of the thesis' misprinted Eq. 2):
``L_D = mean_i [ E_expert softplus(-ℓ_i) + E_policy softplus(ℓ_i) ]``, i.e. the binary cross
entropy with logits with target 1 for expert and 0 for policy transitions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar, NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from teamgail.errors import TeamGailError
from teamgail.spaces import TeamSpec


class Transitions(NamedTuple):
    """A batch of whole-team transitions (one row = one time step of one team)."""

    obs: dict[str, Tensor]
    """{class: [B, N_c, O_c]} observations the actions were taken on."""
    actions: Tensor
    """long [B, N] joint actions in canonical agent order."""


Sampler = Callable[[int], tuple[dict[str, Tensor], Tensor]]
"""``sampler(batch)`` -> (obs {class: [batch, N_c, O_c]}, actions long [batch, N]); a ``Transitions`` fits."""
StepFn = Callable[[tuple[dict[str, Tensor], Tensor], tuple[dict[str, Tensor], Tensor]], dict[str, Tensor]]
"""``step(policy_batch, expert_batch)`` -> detached stats: one update on L_D (``DiscriminatorTrainer.step``, or
the same step compiled as one program by ``algos.imitation``)."""


def mlp(in_dim: int, hidden: int, out_dim: int = 1) -> nn.Sequential:
    """The 2-layer ReLU MLP (hidden-hidden) of every discriminator head (DESIGN "Model": MLP 64-64)."""
    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out_dim)
    )


def one_hot_actions(spec: TeamSpec, actions: Tensor, dtype: torch.dtype) -> dict[str, Tensor]:
    """Per class the one-hot actions {class: [..., N_c, A_c]} of actions long [..., N]."""
    # A comparison, not F.one_hot: its bounds assertion cannot be vmapped (the compiled step, algos.imitation).
    out = {}
    for c in spec.classes:
        a = actions[..., spec.class_slices[c.name]].unsqueeze(-1)
        out[c.name] = (a == torch.arange(c.n_actions, device=a.device)).to(dtype)
    return out


class Discriminator(nn.Module):
    """Base of the variants: ``forward(obs, actions) -> logits [..., N]``, expert high, canonical agent order."""

    logits_expert_is_high: ClassVar[bool] = True
    """Sign convention: a large logit means "this transition looks like the expert's"."""
    trainable: bool
    """False for the ``control`` method: the network stays at its random initialisation (see ``__init__``)."""

    def __init__(self, spec: TeamSpec) -> None:
        super().__init__()
        self.spec = spec
        self.trainable = True

    def forward(self, obs: dict[str, Tensor], actions: Tensor) -> Tensor:  # pragma: no cover - abstract
        """obs {class: [..., N_c, O_c]}, actions long [..., N] -> logits [..., N] (expert high)."""
        raise NotImplementedError


def discriminator_loss(logits_expert: Tensor, logits_policy: Tensor) -> Tensor:
    """L_D = mean_i [E_expert softplus(-ℓ_i) + E_policy softplus(ℓ_i)]: logits [B, N] each -> scalar.

    ``binary_cross_entropy_with_logits`` is exactly softplus(-ℓ) for target 1 and softplus(ℓ) for
    target 0, computed stably (finite at any saturation, unlike log(sigmoid(ℓ))).
    """
    expert = F.binary_cross_entropy_with_logits(logits_expert, torch.ones_like(logits_expert))
    policy = F.binary_cross_entropy_with_logits(logits_policy, torch.zeros_like(logits_policy))
    # With equal agent counts per row the mean over (B, N) equals mean_i of the per-agent means.
    return expert + policy


class DiscriminatorLoss(nn.Module):
    """``(policy obs, policy actions, expert obs, expert actions) -> (L_D, stats)``: one step's loss as a module,
    so a functional step (``algos.step.PopulationStep``) can differentiate and compile it."""

    def __init__(self, disc: Discriminator) -> None:
        super().__init__()
        self.disc = disc

    def forward(
        self,
        policy_obs: dict[str, Tensor],
        policy_actions: Tensor,
        expert_obs: dict[str, Tensor],
        expert_actions: Tensor,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """L_D of a policy batch and an expert batch (obs {class: [B, N_c, O_c]}, actions long [B, N]) and its stats."""
        logits_policy = self.disc(policy_obs, policy_actions)
        logits_expert = self.disc(expert_obs, expert_actions)
        loss = discriminator_loss(logits_expert, logits_policy)
        return loss, _stats(loss, logits_expert.detach(), logits_policy.detach())


def steps_per_rollout(rollout_steps: int, batch: int = 128) -> int:
    """Discriminator steps per iteration, ``rollout_steps // batch`` (at least 1; DESIGN step 3)."""
    return max(1, rollout_steps // batch)


class DiscriminatorTrainer:
    """One Adam over a discriminator's parameters and the BCE step loop shared by every variant.

    With ``disc.trainable`` False (the ``control`` kind) no optimiser is built and ``train`` makes
    no update and needs no demonstrations: the rewards then come from the random initial network,
    which measures what the per-step cost of ``log D`` (the termination bias) achieves alone.
    """

    def __init__(self, disc: Discriminator, lr: float) -> None:
        """``lr``: Adam learning rate (thesis 1e-5, central 1e-3)."""
        if lr <= 0:
            raise TeamGailError(f"the discriminator learning rate must be positive, got {lr}.")
        self.disc = disc
        params = [p for p in disc.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(params, lr=lr) if disc.trainable and params else None

    def step(
        self, policy_batch: tuple[dict[str, Tensor], Tensor], expert_batch: tuple[dict[str, Tensor], Tensor]
    ) -> dict[str, Tensor]:
        """One Adam step on L_D for a policy and an expert batch (obs, actions); returns detached stats."""
        if self.optimizer is None:
            raise TeamGailError("this discriminator is not trainable (the control method); do not call step().")
        self.disc.train()
        logits_policy = self.disc(*policy_batch)
        logits_expert = self.disc(*expert_batch)
        loss = discriminator_loss(logits_expert, logits_policy)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return _stats(loss, logits_expert, logits_policy)

    def train(
        self,
        policy_sampler: Sampler,
        expert_sampler: Sampler | None,
        n_steps: int,
        batch: int = 128,
        step: StepFn | None = None,
    ) -> dict[str, float]:
        """``n_steps`` steps of ``batch`` policy + ``batch`` expert transitions; mean stats, keys ``disc_*``.

        Call it with ``n_steps = steps_per_rollout(rollout_steps, batch)`` once per iteration. For
        the control method it only reports the mean policy logit of one batch (no update). ``step``
        replaces ``self.step`` (a compiled step computing the same update).
        """
        if self.optimizer is None:
            with torch.no_grad():
                logit = self.disc(*policy_sampler(batch)).mean()
            return {"disc_steps": 0.0, "disc_logit_policy": float(logit)}
        if expert_sampler is None:
            raise TeamGailError("training a discriminator needs demonstrations (an expert sampler).")
        totals: dict[str, Tensor] = {}
        take = self.step if step is None else step
        for _ in range(n_steps):
            stats = take(policy_sampler(batch), expert_sampler(batch))
            for k, v in stats.items():
                totals[k] = totals[k] + v if k in totals else v
        out = {k: float(v) / max(n_steps, 1) for k, v in totals.items()}
        out["disc_steps"] = float(n_steps)
        return out


def _stats(loss: Tensor, logits_expert: Tensor, logits_policy: Tensor) -> dict[str, Tensor]:
    """Loss, accuracies (expert classified expert: ℓ > 0; policy classified policy: ℓ < 0) and mean logits."""
    logits_expert, logits_policy = logits_expert.detach(), logits_policy.detach()
    return {
        "disc_loss": loss.detach(),
        "disc_acc_expert": (logits_expert > 0).float().mean(),
        "disc_acc_policy": (logits_policy < 0).float().mean(),
        "disc_logit_expert": logits_expert.mean(),
        "disc_logit_policy": logits_policy.mean(),
    }
