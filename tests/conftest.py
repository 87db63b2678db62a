"""Shared fixtures: tiny environments for tests, and loading a reference implementation under stand-in modules."""

from __future__ import annotations

import contextlib
import sys
import types
from collections.abc import Iterator, Mapping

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


@contextlib.contextmanager
def stand_in_modules(src: str, modules: Mapping[str, types.ModuleType]) -> Iterator[None]:
    """Import from the checkout ``src`` while ``modules`` stand in for packages it needs (old gym, pygame).

    The reference implementations are written for gym < 0.26; only the few names they touch are given.
    ``sys.modules`` and ``sys.path`` are restored afterwards, so no test sees the stand-ins.
    """
    saved = {name: sys.modules.get(name) for name in modules}
    sys.modules.update(modules)
    sys.path.insert(0, src)
    try:
        yield
    finally:
        sys.path.remove(src)
        for name, module in saved.items():
            if module is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = module
