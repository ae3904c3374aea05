"""Learning algorithms: GAE, return normalisation, rollout collection, recurrent PPO and the training iteration."""

from teamgail.algos.minibatches import Minibatch
from teamgail.algos.normalize import ReturnNormalizer
from teamgail.algos.ppo import ExtraLoss, PPOConfig, compute_advantages, ppo_loss, ppo_update
from teamgail.algos.returns import gae, next_values
from teamgail.algos.rollout import RolloutBuffer, RolloutCarry, collect_rollout, start_carry
from teamgail.algos.trainer import Learner, make_learner, train_iteration

__all__ = [
    "ExtraLoss",
    "Learner",
    "Minibatch",
    "PPOConfig",
    "ReturnNormalizer",
    "RolloutBuffer",
    "RolloutCarry",
    "collect_rollout",
    "compute_advantages",
    "gae",
    "make_learner",
    "next_values",
    "ppo_loss",
    "ppo_update",
    "start_carry",
    "train_iteration",
]
