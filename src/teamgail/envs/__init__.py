"""Batched grid-world environments of the thesis, their registry and the PettingZoo face."""

from teamgail.envs.base import BatchedEnv, GridFrame, StepResult
from teamgail.envs.registry import ENVS, env_config, env_ids, make_env

__all__ = ["ENVS", "BatchedEnv", "GridFrame", "StepResult", "env_config", "env_ids", "make_env"]
