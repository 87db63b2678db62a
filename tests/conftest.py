"""Shared fixtures: tiny environments for tests."""

from __future__ import annotations

import torch

from torchparam.envs.base import StepResult, TensorEnv
from torchparam.spaces import ParamActionSpace


class IdentityTask(TensorEnv):
    """One state; action ``good`` with parameter near ``target`` pays 1, everything else 0."""

    def __init__(self, runs: int, good: int = 1, target: float = 0.5, tolerance: float = 0.1, num_actions: int = 3):
        self.runs, self.obs_dim = runs, 1
        self.space = ParamActionSpace.uniform(num_actions, 1, -1.0, 1.0)
        self.good, self.target, self.tolerance = good, target, tolerance

    def reset(self, generator=None):
        return torch.ones(self.runs, 1)

    def step(self, action, generator=None):
        self.space.check(action.action, action.param, self.runs)
        hit = (action.action == self.good) & ((action.param[:, 0] - self.target).abs() < self.tolerance)
        no = torch.zeros(self.runs, dtype=torch.bool)
        obs = torch.ones(self.runs, 1)
        return StepResult(obs, hit.float(), no, no, obs, {})


import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _ieee_subnormals():
    """build_experiment sets flush_denormal process-wide; leave every test as IEEE arithmetic found it."""
    yield
    torch.set_flush_denormal(False)


@pytest.fixture
def one_thread():
    """One torch thread for a test with small tensors (several threads only contend on a shared machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
