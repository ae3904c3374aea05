"""The discriminator contract, the BCE-with-logits loss and the one trainer shared by every variant (§4.2, Eq. 2).

A discriminator maps a batch of whole-team transitions to one logit per agent, expert high:
``forward(obs {class: [..., N_c, O_c]}, actions long [..., N]) -> logits [..., N]`` in canonical
agent order. Variants (``local``, ``central``, ``mixed``) only assemble their inputs (``features``: one
row per logit) and their heads; the loss, the optional gradient penalty on those rows, the optimiser
and the step loop live here, once.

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
from torch.func import vjp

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
StepFn = Callable[
    [tuple[dict[str, Tensor], Tensor], tuple[dict[str, Tensor], Tensor], Tensor | None], dict[str, Tensor]
]
"""``step(policy_batch, expert_batch, mix)`` -> detached stats: one update on L_D (``DiscriminatorTrainer.step``, or
the same step compiled as one program by ``algos.imitation``); ``mix``: the gradient penalty's weights, or None."""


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

    def features(self, obs: dict[str, Tensor], actions: Tensor) -> dict[str, Tensor]:  # pragma: no cover - abstract
        """obs {class: [..., N_c, O_c]}, actions long [..., N] -> input rows {key: [..., R_k, F_k]} (one-hot actions
        included), each row the whole input of one logit."""
        raise NotImplementedError

    def row_logits(self, feats: dict[str, Tensor]) -> dict[str, Tensor]:  # pragma: no cover - abstract
        """Input rows {key: [..., R_k, F_k]} -> one logit per row {key: [..., R_k]}, each a function of its own row."""
        raise NotImplementedError

    def agent_logits(self, rows: dict[str, Tensor]) -> Tensor:
        """Row logits {key: [..., R_k]} -> logits [..., N] in canonical agent order (default: one row per agent, the
        keys being the classes in canonical order)."""
        return torch.cat(list(rows.values()), dim=-1)

    def forward(self, obs: dict[str, Tensor], actions: Tensor) -> Tensor:
        """obs {class: [..., N_c, O_c]}, actions long [..., N] -> logits [..., N] (expert high)."""
        return self.agent_logits(self.row_logits(self.features(obs, actions)))


def class_logits(mlps: nn.ModuleDict, feats: dict[str, Tensor]) -> dict[str, Tensor]:
    """Per class its MLP over every agent's row at once: {class: [..., N_c, F_c]} -> {class: [..., N_c]}."""
    return {name: mlps[name](x).squeeze(-1) for name, x in feats.items()}


def gradient_penalty(disc: Discriminator, expert: dict[str, Tensor], policy: dict[str, Tensor], mix: Tensor) -> Tensor:
    """The WGAN-GP penalty (Gulrajani et al. 2017), as DAC (Kostrikov et al. 2019) puts it on GAIL's discriminator.

    ``mean_rows (‖∇_x ℓ(x̂)‖ − 1)²`` at ``x̂ = u x_E + (1 − u) x_π``: input rows {key: [B, R_k, F_k]} of B expert
    and B policy transitions (``Discriminator.features``), ``mix`` u [B] drawn from U(0, 1) per transition pair.
    Each logit depends on its own row only, so the pullback of ones gives every row's own input gradient. Not in
    the thesis: a regulariser of the unbiased method (docs/results.md, absorbing states).
    """
    u = mix.reshape(-1, 1, 1)
    points = {k: u * expert[k] + (1.0 - u) * policy[k] for k in expert}
    rows, pullback = vjp(disc.row_logits, points)[:2]  # (outputs, pullback); typed as if it had an aux output
    (grads,) = pullback({k: torch.ones_like(v) for k, v in rows.items()})
    norms = torch.cat([torch.linalg.vector_norm(g, dim=-1) for g in grads.values()], dim=-1)  # [B, Σ R_k]
    return ((norms - 1.0) ** 2).mean()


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

    def __init__(self, disc: Discriminator, grad_penalty: float = 0.0) -> None:
        """``grad_penalty``: weight λ_GP of ``gradient_penalty`` added to L_D (0: the thesis' L_D alone)."""
        super().__init__()
        if grad_penalty < 0:
            raise TeamGailError(f"the gradient penalty's weight must be ≥ 0, got {grad_penalty}.")
        self.disc, self.grad_penalty = disc, float(grad_penalty)

    def forward(
        self,
        policy_obs: dict[str, Tensor],
        policy_actions: Tensor,
        expert_obs: dict[str, Tensor],
        expert_actions: Tensor,
        mix: Tensor | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """L_D (+ λ_GP·GP) of a policy and an expert batch (obs {class: [B, N_c, O_c]}, actions long [B, N]) and its
        stats; ``mix`` [B]: the penalty's interpolation weights (needed when λ_GP > 0)."""
        disc = self.disc
        feats_policy, feats_expert = (
            disc.features(policy_obs, policy_actions),
            disc.features(expert_obs, expert_actions),
        )
        logits_policy = disc.agent_logits(disc.row_logits(feats_policy))
        logits_expert = disc.agent_logits(disc.row_logits(feats_expert))
        loss = discriminator_loss(logits_expert, logits_policy)
        stats = _stats(loss, logits_expert, logits_policy)
        if self.grad_penalty > 0:
            if mix is None:
                raise TeamGailError("a gradient penalty needs its interpolation weights (mix).")
            penalty = gradient_penalty(disc, feats_expert, feats_policy, mix)
            loss = loss + self.grad_penalty * penalty
            stats["disc_grad_penalty"] = penalty.detach()
        return loss, stats


def steps_per_rollout(rollout_steps: int, batch: int = 128) -> int:
    """Discriminator steps per iteration, ``rollout_steps // batch`` (at least 1; DESIGN step 3)."""
    return max(1, rollout_steps // batch)


class DiscriminatorTrainer:
    """One Adam over a discriminator's parameters and the BCE step loop shared by every variant.

    With ``disc.trainable`` False (the ``control`` kind) no optimiser is built and ``train`` makes
    no update and needs no demonstrations: the rewards then come from the random initial network,
    which measures what the per-step cost of ``log D`` (the termination bias) achieves alone.
    """

    def __init__(
        self, disc: Discriminator, lr: float, grad_penalty: float = 0.0, generator: torch.Generator | None = None
    ) -> None:
        """``lr``: Adam learning rate (thesis 1e-5, central 1e-3); ``grad_penalty``: λ_GP (``DiscriminatorLoss``), its
        interpolation weights drawn from ``generator`` (required when λ_GP > 0)."""
        if lr <= 0:
            raise TeamGailError(f"the discriminator learning rate must be positive, got {lr}.")
        if grad_penalty > 0 and generator is None:
            raise TeamGailError("a gradient penalty needs a generator for its interpolation weights.")
        self.disc, self.generator = disc, generator
        self.loss = DiscriminatorLoss(disc, grad_penalty)
        """L_D (+ λ_GP·GP) as a module: this trainer's eager step and the compiled program compute it."""
        params = [p for p in disc.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(params, lr=lr) if disc.trainable and params else None

    def step(
        self,
        policy_batch: tuple[dict[str, Tensor], Tensor],
        expert_batch: tuple[dict[str, Tensor], Tensor],
        mix: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """One Adam step on L_D for a policy and an expert batch (obs, actions); returns detached stats."""
        if self.optimizer is None:
            raise TeamGailError("this discriminator is not trainable (the control method); do not call step().")
        self.disc.train()
        loss, stats = self.loss(*policy_batch, *expert_batch, mix)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return stats

    def draw_mix(self, batch: int) -> Tensor | None:
        """The gradient penalty's interpolation weights u [batch] ~ U(0, 1) for one step (None without a penalty)."""
        if self.loss.grad_penalty == 0:
            return None
        assert self.generator is not None
        return torch.rand(batch, generator=self.generator)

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
            stats = take(policy_sampler(batch), expert_sampler(batch), self.draw_mix(batch))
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
