"""Hand-crafted starting policies for the actor's fixed passthrough: MP-DQN's ``initialise_params``.

MP-DQN's published Platform and Goal runs do not learn the parameters from scratch: the actor
starts as ``x(s) = s W + b`` with hand-made ``W`` and ``b`` (cycraig/MP-DQN ``run_platform_pdqn.py``
and ``run_goal_pdqn.py``, ``initial_weights`` and ``initial_bias``), and its MLP learns the rest. A
prior here is the same pair in the learner's units: observations as the learner sees them and
parameters on [-1, 1] (``env.rescale=true``), ``W [S, sum P]`` and ``b [sum P]``, the all-actions
vector in the action order of the space. ``agent.prior=NAME`` picks one; results with a prior are
reported apart from results learned from scratch (docs/BENCHMARKS.md).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from torchparam.errors import ConfigError


def mpdqn_platform(obs_dim: int, width: int) -> tuple[Tensor, Tensor]:
    """Platform: the state-independent run 3, hop 10, leap 400 of ``run_platform_pdqn.py``, on [-1, 1].

    The bounds are run [0, 30], hop [0, 720], leap [0, 430] (gym-platform's PARAMETERS_MIN/MAX), so
    the prior is ``2 x / max - 1``.
    """
    _expect("mpdqn_platform", obs_dim, width, 9, 3)
    native, high = torch.tensor([3.0, 10.0, 400.0]), torch.tensor([30.0, 720.0, 430.0])
    return torch.zeros(obs_dim, width), 2 * native / high - 1


def mpdqn_goal(obs_dim: int, width: int) -> tuple[Tensor, Tensor]:
    """Goal: ``run_goal_pdqn.py``'s ``scale_actions`` weights on the 17 scaled features.

    kick-to x = -0.375 + 0.5 ball_x + 0.0625 keeper-to-ball x (the target walks ahead of the ball),
    kick-to y = 0.8333 ball_y + 0.1111 keeper-to-ball y (which gym-goal ignores: it kicks to (x, x)),
    shoot-goal-left y = +0.8573 and shoot-goal-right y = -0.8573 times the keeper's projection on
    the goal line. Features 10, 11 are the ball's x and y; 14, 15, 16 MP-DQN's extra features
    (``env.make_kwargs.extra_features=true``).
    """
    _expect("mpdqn_goal", obs_dim, width, 17, 4)
    weight, bias = torch.zeros(obs_dim, width), torch.zeros(width)
    weight[[10, 11, 14, 15], 0] = torch.tensor([0.5, 0.0, 0.0625, 0.0])
    weight[[10, 11, 14, 15], 1] = torch.tensor([0.0, 0.8333333333333333, 0.0, 0.1111111111111111])
    weight[16, 2], weight[16, 3] = 0.857346647646219686, -0.857346647646219686
    bias[0] = -0.375
    return weight, bias


PRIORS: dict[str, Callable[[int, int], tuple[Tensor, Tensor]]] = {
    "mpdqn_platform": mpdqn_platform, "mpdqn_goal": mpdqn_goal}


def _expect(name: str, obs_dim: int, width: int, want_obs: int, want_width: int) -> None:
    if (obs_dim, width) != (want_obs, want_width):
        raise ConfigError(f"agent.prior={name} needs {want_obs} observation values and {want_width} parameters, "
                          f"got {obs_dim} and {width}")


def prior(name: str, obs_dim: int, width: int) -> tuple[Tensor, Tensor]:
    """The passthrough ``(W [S, width], b [width])`` of the prior ``name`` (see :data:`PRIORS`)."""
    if name not in PRIORS:
        raise ConfigError(f"agent.prior must be null or one of {sorted(PRIORS)}, got {name!r}")
    return PRIORS[name](obs_dim, width)
