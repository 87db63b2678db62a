"""Constant exploration: a fixed inverse temperature and a fixed Gaussian width."""

from __future__ import annotations

import math

from torch import Tensor

from torchparam.explore.base import Exploration, ExplorationModule, per_run
from torchparam.functional import LOGIT_CLAMP, boltzmann_logits


class FixedExplorer(ExplorationModule):
    """Boltzmann softmax with constant beta and Gaussian parameters with constant sigma.

    The model without active exploration of Khamassi & Tzafestas (2016), Figures 1A, 1B and the
    sigma = 19 baseline of Figure 2.

    Args:
        runs: R.
        num_actions, num_params: K and P of the action space.
        beta: inverse temperature (>= 0).
        sigma: Gaussian width of every action's parameters (> 0).
        clamp: upper bound on ``beta * Q`` (the authors' code uses 700); ``None`` disables it.

    >>> import torch
    >>> ex = FixedExplorer(runs=2, num_actions=3, num_params=1, beta=4.0, sigma=20.0)
    >>> ex(torch.ones(2, 1), torch.zeros(2, 3)).sigma.shape
    torch.Size([2, 3, 1])
    """

    def __init__(self, runs: int, num_actions: int, num_params: int, *, beta: float = 4.0, sigma: float = 19.0,
                 clamp: float | None = LOGIT_CLAMP):
        super().__init__()
        if clamp is not None and math.isnan(clamp):
            raise ValueError(f"explorer.clamp must be a number or null, got {clamp}")
        self.register_buffer("beta", per_run(beta, runs, "explorer.beta", positive=False))
        self.register_buffer("sigma", per_run(sigma, runs, "explorer.sigma"))
        self.num_actions, self.num_params, self.clamp = num_actions, num_params, clamp

    def forward(self, obs: Tensor, q: Tensor) -> Exploration:
        sigma = self.sigma.view(-1, 1, 1).expand(-1, self.num_actions, self.num_params)
        return Exploration(boltzmann_logits(q, self.beta, self.clamp), sigma, self.beta)
