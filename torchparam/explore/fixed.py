"""Constant exploration: a fixed inverse temperature and a fixed Gaussian width."""

from __future__ import annotations

from torch import Tensor

from torchparam.checks import Number, register_hparams
from torchparam.explore.base import Exploration, ExplorationModule, check_clamp
from torchparam.functional import LOGIT_CLAMP, boltzmann_logits


class FixedExplorer(ExplorationModule):
    """Boltzmann softmax with constant beta and Gaussian parameters with constant sigma.

    The model without active exploration of Khamassi & Tzafestas (2016), Figures 1A, 1B and the
    sigma = 19 baseline of Figure 2.

    Args:
        runs: R.
        num_actions, num_params: K and P of the action space.
        beta: inverse temperature (finite, >= 0).
        sigma: Gaussian width of every action's parameters (finite, > 0).
        clamp: upper bound on ``beta * Q`` (> 0; the authors' code uses 700); ``None`` or ``inf`` disables it.

    Raises:
        ConfigError: If a value is out of range; the message names the config key.

    >>> import torch
    >>> ex = FixedExplorer(runs=2, num_actions=3, num_params=1, beta=4.0, sigma=20.0)
    >>> ex(torch.ones(2, 1), torch.zeros(2, 3)).sigma.shape
    torch.Size([2, 3, 1])
    """

    HPARAMS = {"beta": Number(ge=0), "sigma": Number(gt=0)}
    beta: Tensor
    sigma: Tensor

    def __init__(self, runs: int, num_actions: int, num_params: int, *, beta: float = 4.0, sigma: float = 19.0,
                 clamp: float | None = LOGIT_CLAMP):
        super().__init__()
        self.clamp = check_clamp(clamp)
        register_hparams(self, runs, "explorer", beta=beta, sigma=sigma)
        self.num_actions, self.num_params = num_actions, num_params
        self.check_hparams()

    def forward(self, obs: Tensor, q: Tensor) -> Exploration:
        self.check_q(q)
        sigma = self.sigma.view(-1, 1, 1).expand(-1, self.num_actions, self.num_params)
        return Exploration(boltzmann_logits(q, self.beta, self.clamp), sigma, self.beta)
