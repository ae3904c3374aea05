"""What ``make mutation`` mutates: each maths module, the parts of it in scope, and the fast tests that must kill it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Target:
    """One module under mutation."""

    module: str
    """Path under src/teamgail/."""
    tests: tuple[str, ...]
    """Test files (under tests/) run against each mutant: the fast ones that test this module's maths."""
    exclude: tuple[str, ...] = ()
    """Qualified names left out (argument checks, checkpoint plumbing: not maths); ``Class`` covers its methods."""
    include: tuple[str, ...] = ()
    """Names inside an excluded one that are in scope after all (the step's closures inside ``__init__``)."""

    def covers(self, qualname: str) -> bool:
        """Whether mutants inside ``qualname`` (``<module>``, ``f``, ``Class.method``, ``f.inner``) are in scope:
        the longest matching name of ``exclude`` and ``include`` decides; none matching, it is."""
        rules = [(n, False) for n in self.exclude] + [(n, True) for n in self.include]
        matching = [(len(n), keep) for n, keep in rules if qualname == n or qualname.startswith(n + ".")]
        return max(matching)[1] if matching else True


TARGETS: tuple[Target, ...] = (
    Target("algos/returns.py", ("algos/test_returns.py", "algos/test_ppo_math.py")),
    Target(
        "algos/normalize.py",
        ("algos/test_normalize.py", "algos/test_normalize_math.py"),
        exclude=("ReturnNormalizer.state_dict", "ReturnNormalizer.load_state_dict"),
    ),
    Target(
        "algos/ppo.py",
        (
            "algos/test_ppo_math.py",
            "algos/test_ppo_update_math.py",
            "algos/test_fidelity_options.py",
            "algos/test_target_kl.py",
            "algos/test_lr_schedule.py",
        ),
        exclude=("PPOConfig.__post_init__", "ExtraLoss"),  # argument checks and a Protocol: no maths
    ),
    # An epoch's minibatches: which segments each holds, and stacked over members (a population equals its runs).
    Target(
        "algos/minibatches.py",
        ("algos/test_ppo_math.py", "algos/test_ppo_update_math.py", "algos/test_rollout_channel.py"),
    ),
    Target(
        "algos/step.py",
        ("algos/test_step.py", "algos/test_step_math.py", "algos/test_precision.py"),
        exclude=("PopulationStep.__init__",),  # its argument checks, but not the step it builds:
        include=("PopulationStep.__init__.member_loss", "PopulationStep.__init__.update"),
    ),
    # AuxTerms; the discriminator's functional program is execution plumbing (tests/algos/test_compile.py)
    Target(
        "algos/imitation.py",
        ("algos/test_aux_math.py", "algos/test_fidelity_options.py"),
        exclude=("<module>", "Imitation", "DiscriminatorProgram", "_buffers"),
    ),
    Target(
        "discriminators/base.py",
        (
            "discriminators/test_disc_training.py",
            "discriminators/test_disc_math.py",
            "discriminators/test_grad_penalty.py",
        ),
    ),
    Target(
        "discriminators/mixed.py", ("discriminators/test_disc_architectures.py", "discriminators/test_disc_math.py")
    ),
    Target("discriminators/rewards.py", ("discriminators/test_disc_rewards.py",)),
    Target(
        "discriminators/absorbing.py", ("discriminators/test_absorbing.py", "discriminators/test_absorbing_math.py")
    ),
    # The discriminator's history: each lag, its episode mask and the tail carried across rollouts.
    Target("discriminators/history.py", ("discriminators/test_history.py",)),
    Target("nn/comm.py", ("nn/test_comm_math.py", "nn/test_channel.py")),
    # Multi-head attention from the module's weights, against nn.MultiheadAttention itself.
    Target("nn/attention.py", ("nn/test_attention.py", "nn/test_comm_math.py")),
    Target("nn/policy.py", ("nn/test_gru.py", "nn/test_policy.py", "nn/test_channel.py", "algos/test_precision.py")),
    Target("nn/critic.py", ("nn/test_critic_math.py", "nn/test_critic.py", "algos/test_precision.py")),
)
