"""Neural networks of the team: recurrent policy with a differentiable comm channel, and the centralised critic."""

from teamgail.nn.comm import COMM_MODES, AttentionComm, ConcatComm, NoComm, make_comm
from teamgail.nn.critic import CentralCritic
from teamgail.nn.policy import (
    MASK_FILL,
    StepOut,
    TeamPolicy,
    UnrollOut,
    entropy,
    init_parameters,
    log_probs,
    sample_actions,
)

__all__ = [
    "COMM_MODES",
    "MASK_FILL",
    "AttentionComm",
    "CentralCritic",
    "ConcatComm",
    "NoComm",
    "StepOut",
    "TeamPolicy",
    "UnrollOut",
    "entropy",
    "init_parameters",
    "log_probs",
    "make_comm",
    "sample_actions",
]
