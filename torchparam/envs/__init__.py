"""Batched tensor environments."""

from torchparam.envs.base import StepResult, TensorEnv
from torchparam.envs.engagement import EngagementTask
from torchparam.envs.schedule import Schedule

__all__ = ["EngagementTask", "Schedule", "StepResult", "TensorEnv"]
