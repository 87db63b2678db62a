"""The batched environment protocol every torchparam task follows."""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import torch
from torch import Tensor

from torchparam.errors import ConfigError
from torchparam.spaces import ParamAction, ParamActionSpace


def flag(key: str, value: Any) -> bool:
    """``value`` if it is a bool; a :class:`ConfigError` otherwise (``"no"`` or ``0`` would read as a choice)."""
    if not isinstance(value, bool):
        raise ConfigError(f"{key} must be true or false, got {value!r}")
    return value


class StepResult(NamedTuple):
    """What one lockstep transition of R runs returns.

    Attributes:
        obs: ``[R, S]`` observation to act on next (already reset where an episode ended).
        reward: ``[R]``.
        terminated: ``[R]`` bool: the episode ended in a terminal state (no bootstrap).
        truncated: ``[R]`` bool: the episode was cut by a time limit (bootstrap from ``next_obs``).
        next_obs: ``[R, S]`` the state the transition reached, before any reset; TD targets use it.
        info: extra per-run tensors to record (for example ``engagement``), each leading with ``R``.
    """

    obs: Tensor
    reward: Tensor
    terminated: Tensor
    truncated: Tensor
    next_obs: Tensor
    info: dict[str, Tensor]


class TensorEnv:
    """Base class of batched environments: R independent copies advance in lockstep.

    Subclasses set ``space`` (a :class:`ParamActionSpace`), ``runs`` and ``obs_dim`` and implement
    :meth:`reset` and :meth:`step`. Randomness comes only from the generator handed in.
    Environments whose optimal action follows a clock also implement :class:`ScheduledTask`.
    :func:`torchparam.envs.check.check_env` checks that a subclass keeps this contract.
    """

    space: ParamActionSpace
    runs: int
    obs_dim: int
    #: whether an episode ever ends (False: each run is one endless episode, as the paper's task): what counts
    #: episodes (an epsilon schedule, a return-reading explorer, the greedy evaluation) has nothing to count then
    episodic: bool = True

    def reset(self, generator: torch.Generator | None = None) -> Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, action: ParamAction, generator: torch.Generator | None = None) -> StepResult:  # pragma: no cover
        raise NotImplementedError

    def state_dict(self) -> dict[str, Tensor]:
        """Everything needed to continue the environment exactly (used by checkpoints)."""
        return {}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        del state


@runtime_checkable
class ScheduledTask(Protocol):
    """A task whose optimal ``(action, parameter)`` follows a clock, so a loop can step it in compiled chunks.

    ``step(action)`` of such a task is ``respond(action, *optimal(t))`` followed by ``advance(1)``.
    A compiled loop reads the optimal tuples of k steps ahead with :meth:`optimal`, runs
    :meth:`respond` k times inside one compiled call (the tuples as tensors), then moves the clock
    once with ``advance(k)``. Check with ``isinstance(env, ScheduledTask)`` (the methods' presence;
    :class:`~torchparam.envs.engagement.EngagementTask` is one).

    >>> from torchparam.envs.engagement import EngagementTask
    >>> isinstance(EngagementTask(1), ScheduledTask)
    True
    """

    def optimal(self, t: int) -> tuple[int, float]:
        """The optimal ``(0-based action, parameter)`` at step ``t``; reads the schedule, changes nothing."""
        ...

    def respond(self, action: ParamAction, a_star: int | Tensor, mu_star: float | Tensor) -> StepResult:
        """Step the dynamics for ``action`` when ``(a_star, mu_star)`` is optimal, without moving the clock."""
        ...

    def advance(self, k: int) -> None:
        """Move the task's clock on by ``k >= 0`` steps (after ``k`` calls of :meth:`respond`)."""
        ...
