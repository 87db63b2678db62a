"""Batched tensor environments."""

from torchparam.envs.base import StepResult, TensorEnv
from torchparam.envs.engagement import EngagementTask
from torchparam.envs.gym_adapter import GymAdapter, ScaledParams
from torchparam.envs.multi_context import MultiContextEngagement
from torchparam.envs.schedule import Schedule

__all__ = ["EngagementTask", "GymAdapter", "MultiContextEngagement", "ScaledParams", "Schedule", "StepResult",
           "TensorEnv"]
