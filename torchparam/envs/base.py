"""The batched environment protocol every torchparam task follows."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchparam.spaces import ParamAction, ParamActionSpace


class StepResult(NamedTuple):
    """What one lockstep transition of R runs returns.

    Attributes:
        obs: ``[R, S]`` observation to act on next (already reset where an episode ended).
        reward: ``[R]``.
        terminated: ``[R]`` bool: the episode ended in a terminal state (no bootstrap).
        truncated: ``[R]`` bool: the episode was cut by a time limit (bootstrap from ``next_obs``).
        next_obs: ``[R, S]`` the state the transition reached, before any reset; TD targets use it.
        info: extra per-run tensors to record (for example ``engagement``).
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
    Environments that have a schedule of optimal actions also implement :meth:`optimal`.
    """

    space: ParamActionSpace
    runs: int
    obs_dim: int

    def reset(self, generator: torch.Generator | None = None) -> Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, action: ParamAction, generator: torch.Generator | None = None) -> StepResult:  # pragma: no cover
        raise NotImplementedError

    def state_dict(self) -> dict[str, Tensor]:
        """Everything needed to continue the environment exactly (used by checkpoints)."""
        return {}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        del state
