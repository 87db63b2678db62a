"""The ExplorationModule interface: how to choose now, and what to learn from what happened."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from torchparam.functional import sample_categorical
from torchparam.spaces import ParamAction, ParamActionSpace

#: The authors' code never lets a Gaussian width fall below this.
SIGMA_FLOOR = 0.1


class Exploration(NamedTuple):
    """How to explore right now.

    Attributes:
        logits: ``[R, K]`` softmax logits over the discrete actions.
        sigma: ``[R, K, P]`` Gaussian widths of every action's parameters.
        beta: ``[R]`` the inverse temperature in force (for logs).
    """

    logits: Tensor
    sigma: Tensor
    beta: Tensor


class Decision(NamedTuple):
    """A sampled action together with the distribution it came from."""

    action: ParamAction
    probs: Tensor  # [R, K] probabilities of the discrete choice
    sigma: Tensor  # [R, P] width used for the executed action's parameters
    beta: Tensor  # [R]


class Transition(NamedTuple):
    """What an explorer may learn from: one lockstep step of R runs."""

    obs: Tensor
    action: ParamAction
    reward: Tensor
    next_obs: Tensor
    terminated: Tensor
    truncated: Tensor


class ExplorationModule(nn.Module):
    """Base class of exploration controllers; their state lives in buffers.

    Subclasses implement :meth:`forward` (logits and widths now) and, when they learn,
    :meth:`observe`. :meth:`act` samples the discrete action from the softmax and its parameters
    from a Gaussian around the actor's ``theta``; override it for other distributions.
    :meth:`stats` returns per-run tensors to log, keyed by TensorBoard tag.
    """

    def forward(self, obs: Tensor, q: Tensor) -> Exploration:  # pragma: no cover - interface
        raise NotImplementedError

    def observe(self, transition: Transition) -> None:
        """Learn from the transition that just happened (default: nothing to learn)."""

    def stats(self) -> dict[str, Tensor]:
        """Per-run ``[R]`` (or ``[R, K]``) tensors describing the explorer's state, for logs."""
        return {}

    def act(self, obs: Tensor, q: Tensor, theta: Tensor, space: ParamActionSpace,
            generator: torch.Generator | None) -> Decision:
        """Sample one parameterized action per run.

        Args:
            obs: ``[R, S]`` observations.
            q: ``[R, K]`` action values from the agent's Q-head.
            theta: ``[R, K, P]`` the actor's current parameters.
            space: the action space (bounds, grid).
            generator: the source of randomness.
        """
        exp = self(obs, q)
        action, probs = sample_categorical(exp.logits, generator)
        rows = torch.arange(action.shape[0], device=action.device)
        sigma = exp.sigma[rows, action].clamp(min=SIGMA_FLOOR)
        param = space.gaussian(action, theta[rows, action], sigma, generator)
        return Decision(ParamAction(action, param), probs, sigma, exp.beta)


def per_run(value: float, runs: int, name: str, positive: bool = True) -> Tensor:
    """A constant as an ``[R]`` buffer, checked."""
    if positive and not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")
    if not positive and value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")
    return torch.full((runs,), float(value))
