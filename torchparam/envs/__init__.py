"""Batched tensor environments (the Gymnasium side loads only when it is asked for)."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from typing import Any

from torchparam.envs.base import ScheduledTask, StepResult, TensorEnv
from torchparam.envs.check import check_env
from torchparam.envs.engagement import EngagementTask
from torchparam.envs.multi_context import MultiContextEngagement
from torchparam.envs.schedule import Schedule

#: Names served from modules that import Gymnasium, loaded on first use (``torchparam.envs.GymAdapter``).
_LAZY = {"GymAdapter": "torchparam.envs.gym_adapter", "ScaledParams": "torchparam.envs.gym_adapter"}

#: Gymnasium environments of torchparam: id -> entry point. Each truncates its own episodes, so no
#: ``TimeLimit`` is added. An entry whose module is not there (a part still being written) is left out.
GYMNASIUM_ENVS = {"torchparam/Platform-v0": "torchparam.envs.platform:PlatformEnv",
                  "torchparam/Goal-v0": "torchparam.envs.goal:GoalEnv",
                  "torchparam/Moving-v0": "torchparam.envs.hybrid:MovingEnv",
                  "torchparam/Sliding-v0": "torchparam.envs.hybrid:SlidingEnv"}

__all__ = ["EngagementTask", "GymAdapter", "MultiContextEngagement", "ScaledParams", "Schedule", "ScheduledTask",
           "StepResult", "TensorEnv", "check_env", "register_gymnasium_env", "register_gymnasium_envs"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def register_gymnasium_env(env_id: str) -> None:
    """Register one of :data:`GYMNASIUM_ENVS` with Gymnasium (safe to call more than once).

    Registration needs only the entry point's name, so the env's module is imported by
    ``gymnasium.make``, not here (that module may itself be the one being imported right now).
    """
    import gymnasium

    if env_id not in gymnasium.registry:
        gymnasium.register(id=env_id, entry_point=GYMNASIUM_ENVS[env_id], max_episode_steps=None)


def _register_now() -> None:
    for env_id, entry_point in GYMNASIUM_ENVS.items():
        if importlib.util.find_spec(entry_point.split(":")[0]) is not None:
            register_gymnasium_env(env_id)


class _AfterGymnasium(importlib.abc.MetaPathFinder):
    """Registers torchparam's environments right after ``gymnasium`` itself has been imported.

    It finds nothing itself: it asks the other finders for ``gymnasium``'s spec and wraps the
    loader's ``exec_module``, so the registration runs once the package is complete, then it leaves
    ``sys.meta_path``.
    """

    def find_spec(self, name: str, path: Any = None, target: Any = None) -> Any:
        if name != "gymnasium":
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                break
        else:
            return None
        loader = spec.loader
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        run = loader.exec_module

        def exec_module(module: Any) -> None:
            run(module)
            if self in sys.meta_path:
                sys.meta_path.remove(self)
            _register_now()

        loader.exec_module = exec_module  # type: ignore[method-assign]  # this loader serves gymnasium only
        return spec


def register_gymnasium_envs() -> None:
    """Make ``gymnasium.make("torchparam/Platform-v0")`` (and the other :data:`GYMNASIUM_ENVS`) work, without importing
    Gymnasium before it is needed.

    If Gymnasium is imported already, the environments are registered now; otherwise they are
    registered the moment it is imported (a finder on ``sys.meta_path`` that leaves once it has
    served). ``import torchparam`` calls this; calling it again does nothing more.
    """
    if "gymnasium" in sys.modules:
        _register_now()
    elif not any(isinstance(finder, _AfterGymnasium) for finder in sys.meta_path):
        sys.meta_path.insert(0, _AfterGymnasium())
