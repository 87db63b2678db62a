"""Parameterized action spaces: K discrete actions, each with P continuous parameters."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

from torchparam.checks import integer, number
from torchparam.errors import ConfigError
from torchparam.functional import draw, sample_categorical


class ParamAction(NamedTuple):
    """One parameterized action per run.

    Attributes:
        action: discrete action index, ``[R]`` long, 0-based (the paper's a1 is 0).
        param: the executed parameters of that action, ``[R, P]``.

    >>> ParamAction(torch.tensor([0, 5]), torch.tensor([[10.0], [-3.0]])).action.tolist()   # a1 and a6
    [0, 5]
    """

    action: Tensor
    param: Tensor


class ParamActionSpace:
    """K discrete actions, each carrying P bounded continuous parameters.

    Every action has the same number of parameters P (actions with fewer parameters pad theirs
    and ignore the padding). Parameters are continuous within ``[low, high]`` or, when ``grid``
    is given, restricted to the points of that grid (the authors' MATLAB code uses 41 points).

    Args:
        low: lower bounds, ``[K, P]``.
        high: upper bounds, ``[K, P]``; must exceed ``low`` everywhere.
        grid: optional 1-D tensor of allowed parameter values (shared by all actions).
        sizes: how many of the P slots each action uses (default: all P), for learners that keep
            one vector of every action's real parameters (P-DQN).

    >>> space = ParamActionSpace.uniform(6, 1, -100.0, 100.0)
    >>> space.num_actions, space.num_params
    (6, 1)
    """

    def __init__(self, low: Tensor, high: Tensor, grid: Tensor | None = None, sizes: Sequence[int] | None = None):
        low = torch.as_tensor(low, dtype=torch.float32)
        high = torch.as_tensor(high, dtype=torch.float32)
        if low.ndim != 2 or low.shape != high.shape:
            raise ConfigError(
                f"ParamActionSpace: low and high must both be [K, P], got {tuple(low.shape)} and {tuple(high.shape)}"
            )
        if not bool((high > low).all()):
            raise ConfigError(f"ParamActionSpace: every bound must have low < high, got low={low.tolist()} "
                              f"high={high.tolist()}")
        if grid is not None:
            grid = torch.as_tensor(grid, dtype=torch.float32).flatten()
            if grid.numel() < 2:
                raise ConfigError(f"ParamActionSpace: grid needs at least 2 points, got {grid.numel()}")
            grid = grid.sort().values
        self.low, self.high, self.grid = low, high, grid
        k, p = low.shape
        self.sizes = [p] * k if sizes is None else [integer(f"ParamActionSpace: sizes[{i}]", n, ge=0, le=p)
                                                    for i, n in enumerate(sizes)]
        if len(self.sizes) != k:
            raise ConfigError(f"ParamActionSpace: sizes must give one number per action ({k}), got {list(sizes or [])}")
        #: ``(low, high)`` as numbers when every action shares them (clipping is then one clamp), else None
        self.shared_bounds = ((float(low.flatten()[0]), float(high.flatten()[0]))
                              if bool((low == low.flatten()[0]).all() & (high == high.flatten()[0]).all()) else None)

    @classmethod
    def uniform(cls, num_actions: int, num_params: int, low: float, high: float, grid_points: int | None = None):
        """K actions with identical bounds; ``grid_points`` evenly spaced values when given."""
        num_actions = integer("ParamActionSpace: num_actions", num_actions, ge=1)
        num_params = integer("ParamActionSpace: num_params", num_params, ge=1)
        if grid_points is not None:
            grid_points = integer("ParamActionSpace: grid_points", grid_points, ge=0)
        low, high = number("ParamActionSpace: low", low), number("ParamActionSpace: high", high)
        lo = torch.full((num_actions, num_params), float(low))
        hi = torch.full((num_actions, num_params), float(high))
        grid = torch.linspace(float(low), float(high), grid_points) if grid_points else None
        return cls(lo, hi, grid)

    @property
    def num_actions(self) -> int:
        return self.low.shape[0]

    @property
    def num_params(self) -> int:
        return self.low.shape[1]

    def to(self, device: torch.device | str) -> ParamActionSpace:
        grid = None if self.grid is None else self.grid.to(device)
        return ParamActionSpace(self.low.to(device), self.high.to(device), grid, self.sizes)

    def bounds_of(self, action: Tensor) -> tuple[Tensor, Tensor]:
        """Bounds of the chosen actions, each ``[R, P]``."""
        return self.low.to(action.device)[action], self.high.to(action.device)[action]

    def clip(self, action: Tensor, param: Tensor) -> Tensor:
        """Clip parameters into the chosen actions' bounds (snapped to the grid when there is one)."""
        if self.shared_bounds is not None:
            param = param.clamp(*self.shared_bounds)  # the same numbers as the general case, in one op
        else:
            low, high = self.bounds_of(action)
            param = torch.maximum(torch.minimum(param, high), low)
        if self.grid is not None:
            grid = self.grid.to(param.device)
            param = grid[(param.unsqueeze(-1) - grid).abs().argmin(-1)]
        return param

    def gaussian(self, action: Tensor, mean: Tensor, sigma: Tensor, generator: torch.Generator | None) -> Tensor:
        """Draw the parameters of ``action`` from N(mean, sigma^2), kept within the action's bounds.

        Continuous spaces clip the Gaussian draw. Grid spaces evaluate the Gaussian on the grid
        and renormalise (the authors' code); the normalisation runs in log space, so a centre far
        outside the grid selects the nearest grid point instead of underflowing to all zeros.

        Args:
            action: ``[R]`` chosen actions.
            mean: ``[R, P]`` centres (the actor's parameters of the chosen actions).
            sigma: ``[R, P]`` widths, > 0.
            generator: the source of randomness.

        Returns:
            ``[R, P]`` executed parameters.
        """
        if self.grid is None:
            noise = draw("normal", mean.shape, generator, device=mean.device, dtype=mean.dtype)
            return self.clip(action, mean + sigma * noise)
        grid = self.grid.to(mean.device, mean.dtype)
        low, high = self.bounds_of(action)
        logits = -((grid - mean.unsqueeze(-1)) ** 2) / (2.0 * sigma.unsqueeze(-1) ** 2)
        outside = (grid < low.unsqueeze(-1)) | (grid > high.unsqueeze(-1))
        logits = logits.masked_fill(outside, float("-inf"))
        idx, _ = sample_categorical(logits.flatten(0, -2), generator)
        return grid[idx.view(mean.shape)]

    def uniform_sample(self, action: Tensor, generator: torch.Generator | None) -> Tensor:
        """Parameters drawn uniformly within the chosen actions' bounds (on the grid when there is one)."""
        low, high = self.bounds_of(action)
        u = draw("uniform", low.shape, generator, device=low.device, dtype=low.dtype)
        return self.clip(action, low + u * (high - low))

    def check(self, action: Tensor, param: Tensor, runs: int) -> None:
        """Raise ``ValueError`` naming what was expected when an action batch has the wrong form.

        On a GPU the range of the action indices is checked by a device-side assertion instead, so that
        checking never waits for the device.
        """
        if not isinstance(action, Tensor) or action.shape != (runs,) or action.dtype not in (torch.int64, torch.int32):
            got = f"{tuple(action.shape)} {action.dtype}" if isinstance(action, Tensor) else type(action).__name__
            raise ValueError(f"action must be a [{runs}] integer tensor, got {got}")
        if not isinstance(param, Tensor) or param.shape != (runs, self.num_params) or not param.is_floating_point():
            got = f"{tuple(param.shape)} {param.dtype}" if isinstance(param, Tensor) else type(param).__name__
            raise ValueError(f"param must be a [{runs}, {self.num_params}] float tensor, got {got}")
        if action.device.type != "cpu":  # no host synchronisation: a device-side assertion instead of ValueError
            torch._assert_async(((action >= 0) & (action < self.num_actions)).all(),
                                f"action must lie in [0, {self.num_actions - 1}]")
            return
        low, high = torch.aminmax(action)
        if low.item() < 0 or high.item() >= self.num_actions:
            raise ValueError(f"action must lie in [0, {self.num_actions - 1}], got values {action.unique().tolist()}")


def action_names(num_actions: int) -> Sequence[str]:
    """The paper's 1-based names a1..aK, for logs and configs."""
    return [f"a{k + 1}" for k in range(num_actions)]
