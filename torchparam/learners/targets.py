"""Pure target and gradient maths of the deep learners, with shape checks: n-step, Monte-Carlo, mixed, inverting.

Every function takes tensors that lead with the run axis ``R`` (then usually a batch axis ``B``),
checks their shapes and returns new tensors; the learners that hold networks and buffers call them.
Bootstrapping goes through truncation (a time limit) and never through termination.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchparam.errors import ConfigError


def _same(name: str, x: Tensor, shape: torch.Size | tuple[int, ...]) -> None:
    if tuple(x.shape) != tuple(shape):
        raise ConfigError(f"{name} must have shape {list(shape)}, got {list(x.shape)}")


def _per_run(value: float | Tensor, ndim: int) -> float | Tensor:
    """A float as it is; an ``[R]`` tensor viewed to broadcast over ``ndim - 1`` trailing axes."""
    if isinstance(value, Tensor) and value.ndim == 1:
        return value.view(-1, *([1] * (ndim - 1)))
    return value


def bootstrapped_target(reward: Tensor, discount: Tensor, next_value: Tensor) -> Tensor:
    """``reward + discount * next_value``: the (n-step) Q-learning target.

    Args:
        reward: ``[R, B]`` the (discounted sum of) rewards up to the bootstrap state.
        discount: ``[R, B]`` ``gamma^m`` for an m-step window, 0 where the window ended in a terminal state.
        next_value: ``[R, B]`` ``max_k Q'(s_m, k, x'(s_m))`` at the bootstrap state.

    Returns:
        ``[R, B]`` targets.

    >>> bootstrapped_target(torch.tensor([[1.0]]), torch.tensor([[0.9]]), torch.tensor([[2.0]]))
    tensor([[2.8000]])
    """
    _same("discount", discount, reward.shape)
    _same("next_value", next_value, reward.shape)
    return reward + discount * next_value


class NStep(NamedTuple):
    """An n-step window of every sampled transition (see :func:`n_step_return`).

    Attributes:
        reward: ``[R, B]`` ``sum_{j<m} gamma^j r_j`` over the m steps of the window.
        discount: ``[R, B]`` ``gamma^m``, or 0 if the window ended in a terminal state.
        last: ``[R, B]`` long, ``m - 1``: the offset of the window's last transition (its ``next_obs`` is
            the bootstrap state).
    """

    reward: Tensor
    discount: Tensor
    last: Tensor


def n_step_return(rewards: Tensor, terminated: Tensor, ended: Tensor, valid: Tensor, gamma: float | Tensor) -> NStep:
    """Truncated n-step returns of windows of consecutive transitions (Sutton & Barto 2018, ch. 7).

    The window of a transition holds it and the n - 1 that followed it in the same run. It stops at
    the first transition that ended its episode (``ended``: terminated or truncated) or before the
    first one that does not exist yet (``valid`` False: past the newest transition of the buffer),
    so a window has m >= 1 steps. A window ending in a termination does not bootstrap (discount 0);
    one ending by truncation or by reaching n steps bootstraps from the ``next_obs`` of its last
    transition with ``gamma^m``. ``n = 1`` gives the one-step target.

    Args:
        rewards: ``[R, B, n]`` rewards of the window's transitions (entry 0 is the sampled one).
        terminated: ``[R, B, n]`` bool.
        ended: ``[R, B, n]`` bool, the transition ended its episode (terminated or truncated).
        valid: ``[R, B, n]`` bool, the transition exists (entry 0 must be valid).
        gamma: discount in [0, 1], a float or ``[R]``.

    Returns:
        An :class:`NStep` of ``[R, B]`` tensors.

    >>> r = torch.tensor([[[1.0, 1.0, 1.0]]]); f = torch.zeros(1, 1, 3, dtype=torch.bool)
    >>> out = n_step_return(r, f, f, ~f, 0.5)
    >>> out.reward.item(), out.discount.item(), out.last.item()
    (1.75, 0.125, 2)
    """
    if rewards.ndim != 3:
        raise ConfigError(f"rewards must be [R, B, n], got {list(rewards.shape)}")
    for name, x in (("terminated", terminated), ("ended", ended), ("valid", valid)):
        _same(name, x, rewards.shape)
    if not bool(valid[..., 0].all()):
        raise ConfigError("valid[..., 0] must be True: every window starts at an existing transition")
    n = rewards.shape[-1]
    # alive[j]: step j belongs to the window (it exists and no earlier step ended the episode)
    stop_before = torch.zeros_like(ended)
    stop_before[..., 1:] = ended[..., :-1]
    alive = valid & ~torch.cumsum(stop_before | ~valid, dim=-1).bool()
    steps = torch.arange(n, device=rewards.device, dtype=rewards.dtype)
    g = gamma.view(-1, 1, 1) if isinstance(gamma, Tensor) and gamma.ndim == 1 else torch.as_tensor(gamma)
    powers = (g.to(rewards.dtype) ** steps).expand_as(rewards)  # gamma^j
    reward = (rewards * powers * alive).sum(-1)
    m = alive.sum(-1)
    last = m - 1
    term_last = terminated.gather(-1, last.unsqueeze(-1)).squeeze(-1)
    g_runs = g.view(-1, 1) if g.ndim else g  # [R, 1] or a scalar
    discount = (g_runs.to(rewards.dtype) ** m.to(rewards.dtype)).masked_fill(term_last, 0.0)  # gamma^m
    return NStep(reward, discount, last)


def discounted_returns(rewards: Tensor, mask: Tensor, gamma: float) -> Tensor:
    """Monte-Carlo returns ``G_j = sum_{i >= j} gamma^(i - j) r_i`` of episodes laid out along the last axis.

    Args:
        rewards: ``[N, L]`` rewards of N episodes (step 0 first); entries past an episode's end are ignored.
        mask: ``[N, L]`` bool, True on the steps of the episode.
        gamma: discount in [0, 1].

    Returns:
        ``[N, L]`` returns (0 where ``mask`` is False).

    >>> discounted_returns(torch.tensor([[1.0, 0.0, 2.0]]), torch.ones(1, 3, dtype=torch.bool), 0.5)
    tensor([[1.5000, 1.0000, 2.0000]])
    """
    if rewards.ndim != 2:
        raise ConfigError(f"rewards must be [N, L], got {list(rewards.shape)}")
    _same("mask", mask, rewards.shape)
    length = rewards.shape[1]
    i = torch.arange(length, device=rewards.device, dtype=rewards.dtype)
    expo = i.view(1, -1) - i.view(-1, 1)  # [j, i]: i - j
    weights = torch.where(expo >= 0, torch.as_tensor(gamma, dtype=rewards.dtype) ** expo.clamp(min=0),
                          torch.zeros((), dtype=rewards.dtype))
    return (rewards * mask) @ weights.T * mask


def mixed_target(monte_carlo: Tensor, bootstrapped: Tensor, beta: float | Tensor,
                 valid: Tensor | None = None) -> Tensor:
    """MP-DQN's mix of on-policy and off-policy targets: ``beta * G_MC + (1 - beta) * y``.

    Bester, James & Konidaris 2019 (MP-DQN, ``agents/pdqn_nstep.py``, after Hausknecht & Stone 2016b).
    Where the Monte-Carlo return is not known yet (``valid`` False: the transition's episode has
    not ended), the bootstrapped target is used alone.

    Args:
        monte_carlo: ``[R, B]`` Monte-Carlo returns.
        bootstrapped: ``[R, B]`` bootstrapped targets.
        beta: weight of the Monte-Carlo return in [0, 1], a float or ``[R]``.
        valid: ``[R, B]`` bool, or None (every return known).

    >>> mixed_target(torch.tensor([[1.0, 1.0]]), torch.tensor([[0.0, 0.0]]), 0.25, torch.tensor([[True, False]]))
    tensor([[0.2500, 0.0000]])
    """
    _same("bootstrapped", bootstrapped, monte_carlo.shape)
    b = _per_run(beta, 2)
    mixed = b * monte_carlo + (1 - b) * bootstrapped
    if valid is None:
        return mixed
    _same("valid", valid, monte_carlo.shape)
    return torch.where(valid, mixed, bootstrapped)


def invert_gradients(grad: Tensor, value: Tensor, low: Tensor | float, high: Tensor | float) -> Tensor:
    """Hausknecht & Stone's (2016) inverting gradients for a bounded parameter, as MP-DQN applies them.

    ``grad`` is the ascent direction ``dQ/dx``. Where it points up (``grad > 0``) it is scaled by
    ``(high - x) / (high - low)``, where it points down by ``(x - low) / (high - low)``; so the step
    shrinks as x approaches the bound it moves to, and reverses once x has passed it
    (``agents/pdqn.py``, ``_invert_gradients``).

    Args:
        grad: ``[..., P]`` ascent directions.
        value: ``[..., P]`` the current parameters x.
        low, high: bounds, floats or tensors broadcasting to ``[..., P]``.

    Returns:
        The scaled directions, ``grad``'s shape.

    >>> invert_gradients(torch.tensor([1.0, -1.0]), torch.tensor([0.5, 0.5]), -1.0, 1.0)
    tensor([ 0.2500, -0.7500])
    """
    _same("value", value, grad.shape)
    width = high - low
    up = (high - value) / width
    down = (value - low) / width
    return torch.where(grad > 0, grad * up, grad * down)


def cacla_direction(executed: Tensor, current: Tensor, advantage: Tensor) -> Tensor:
    """The CACLA-style actor direction: toward executed parameters that beat the actor's own.

    Van Hasselt & Wiering 2007 move the actor toward an executed action when its TD error is
    positive; here the step is also scaled by that advantage (``A > 0``), as in the paper's
    delta-scaled rule (Caluwaerts et al. 2012), and is 0 where ``A <= 0``.

    Args:
        executed: ``[R, B, P]`` executed parameters of the chosen actions.
        current: ``[R, B, P]`` the actor's parameters of the same actions.
        advantage: ``[R, B]`` value of the executed parameters minus that of the actor's own.

    Returns:
        ``[R, B, P]`` ``max(A, 0) * (executed - current)``.

    >>> cacla_direction(torch.tensor([[[1.0]]]), torch.tensor([[[0.0]]]), torch.tensor([[-1.0]])).item()
    0.0
    """
    _same("current", current, executed.shape)
    _same("advantage", advantage, executed.shape[:-1])
    return advantage.clamp(min=0).unsqueeze(-1) * (executed - current)
