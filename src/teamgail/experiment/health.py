"""Numerical health of each training iteration: a fault stops the run before it is evaluated or checkpointed.

Checked after every iteration (``HealthMonitor.check``), in this order:

1. every logged statistic is finite, except those that are NaN by definition when no episode
   finished in the rollout (``mean_episode_length``, ``success_rate``);
2. every parameter of the policy, critic, discriminator and reverse model is finite — a NaN
   gradient survives ``clip_grad_norm_`` (the clip coefficient becomes NaN) and Adam then writes
   NaN into every parameter, so this is where a poisoned update shows up;
3. the mean pre-clip gradient norm stays below ``grad_norm_limit`` (exploding gradients; normal
   runs log 0.1–1 against a clip of 5, so the default 10^4 never trips on a healthy run);
4. the discriminator is not saturated: both accuracies 1.0 and mean logits beyond
   ±``saturation_logit`` (D within 2e-9 of 0 and 1) for ``saturation_patience`` consecutive
   iterations. Then its gradients vanish and the reward stops carrying information (thesis §4.2);
   healthy runs keep |mean logit| below 1 at the thesis' disc lr 1e-5.

The run loop raises ``NumericalError`` with the problem, so the checkpoint on disk is always the
last healthy one: a bad state is never written over it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import nn

from teamgail.errors import TeamGailError

GRAD_NORM_LIMIT = 1e4
"""Largest acceptable mean pre-clip gradient norm of an iteration (healthy runs: 0.1–1)."""
SATURATION_LOGIT = 20.0
"""|mean logit| beyond which a perfectly separating discriminator counts as saturated (σ(20) = 1 - 2e-9)."""
SATURATION_PATIENCE = 10
"""Consecutive saturated iterations that stop the run (one saturated iteration can recover)."""
MAY_BE_NAN = frozenset({"mean_episode_length", "success_rate"})
"""Stats that are NaN by definition when no episode finished during the rollout."""


class NumericalError(TeamGailError):
    """Training produced a non-finite value, exploding gradients or a saturated discriminator."""


@dataclass
class HealthMonitor:
    """Checks an iteration's stats and the parameters; remembers how long the discriminator has been saturated."""

    grad_norm_limit: float = GRAD_NORM_LIMIT
    saturation_logit: float = SATURATION_LOGIT
    saturation_patience: int = SATURATION_PATIENCE
    saturated_for: int = 0

    def check(self, stats: Mapping[str, float], modules: Mapping[str, nn.Module | None]) -> str | None:
        """The first problem of this iteration in words, or None when it is healthy."""
        for key, value in stats.items():
            if key not in MAY_BE_NAN and not key.startswith("time_") and not math.isfinite(value):
                return f"{key} is {value}"
        bad = nonfinite_parameter(modules)
        if bad is not None:
            return f"parameter {bad} is not finite"
        grad_norm = stats.get("grad_norm", 0.0)
        if grad_norm > self.grad_norm_limit:
            return f"exploding gradients (mean grad_norm {grad_norm:.3g} > {self.grad_norm_limit:.3g})"
        return self._saturation(stats)

    def _saturation(self, stats: Mapping[str, float]) -> str | None:
        keys = ("disc_acc_expert", "disc_acc_policy", "disc_logit_expert", "disc_logit_policy")
        if not all(k in stats for k in keys):  # rl runs and the untrained control discriminator
            return None
        acc_e, acc_p, logit_e, logit_p = (stats[k] for k in keys)
        saturated = acc_e >= 1.0 and acc_p >= 1.0 and min(logit_e, -logit_p) > self.saturation_logit
        self.saturated_for = self.saturated_for + 1 if saturated else 0
        if self.saturated_for < self.saturation_patience:
            return None
        return (
            f"the discriminator is saturated (accuracy 1.0 and mean logits {logit_e:+.3g} expert / "
            f"{logit_p:+.3g} policy for {self.saturated_for} iterations), so its reward carries no signal; "
            "lower imitation.disc_lr"
        )


def nonfinite_parameter(modules: Mapping[str, nn.Module | None]) -> str | None:
    """``module.parameter`` of the first parameter holding a NaN or inf, or None."""
    with torch.no_grad():
        for name, module in modules.items():
            if module is None:
                continue
            for pname, p in module.named_parameters():
                if not bool(torch.isfinite(p).all()):
                    return f"{name}.{pname}"
    return None
