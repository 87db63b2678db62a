"""MP-DQN's exploration: epsilon-greedy over the discrete actions, linearly annealed, plus Ornstein-Uhlenbeck noise."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from torchparam.checks import integer, number


class OrnsteinUhlenbeck(nn.Module):
    """An Ornstein-Uhlenbeck process per run: ``X <- X + theta (mu - X) + sigma N(0, I)`` (Uhlenbeck & Ornstein 1930).

    The discretised process of DDPG (Lillicrap et al. 2016) and MP-DQN (``agents/utils/noise.py``:
    unit time step, no sqrt(dt)). Its stationary law is N(mu, sigma^2 / (1 - (1 - theta)^2)), and
    consecutive samples are correlated with coefficient ``1 - theta``. The state is a buffer.

    Args:
        runs: R.
        dim: the width of the process.
        theta: mean reversion in (0, 1] (MP-DQN: 0.15).
        sigma: noise scale >= 0 (MP-DQN's Platform: 1e-4).
        mu: the mean.

    >>> ou = OrnsteinUhlenbeck(2, 3, sigma=0.0)
    >>> ou.sample(torch.Generator().manual_seed(0)).abs().sum().item()
    0.0
    """

    state: Tensor

    def __init__(self, runs: int, dim: int, *, theta: float = 0.15, sigma: float = 1e-4, mu: float = 0.0):
        super().__init__()
        integer("runs", runs, ge=1)
        integer("dim", dim, ge=1)
        self.theta = number("ou_theta", theta, gt=0, le=1)
        self.sigma = number("ou_sigma", sigma, ge=0)
        self.mu = number("ou_mu", mu)
        self.register_buffer("state", torch.full((runs, dim), self.mu))

    @torch.no_grad()
    def sample(self, generator: torch.Generator | None = None) -> Tensor:
        """Advance the process one step and return its new state, ``[R, dim]`` (a copy)."""
        noise = torch.randn(self.state.shape, generator=generator, device=self.state.device)
        self.state.add_(self.theta * (self.mu - self.state) + self.sigma * noise)
        return self.state.clone()

    @torch.no_grad()
    def reset(self, mask: Tensor | None = None) -> None:
        """Back to ``mu`` (every run, or the runs where ``mask [R]`` is True)."""
        if mask is None:
            self.state.fill_(self.mu)
        else:
            self.state[mask] = self.mu


class EpsilonOU(nn.Module):
    """Epsilon-greedy over discrete actions, annealed per episode, with Ornstein-Uhlenbeck parameter noise.

    MP-DQN's exploration on Platform and Goal (Bester, James & Konidaris 2019; ``agents/pdqn.py``,
    ``act`` and ``end_episode``): with probability epsilon the discrete action is uniform, otherwise
    ``argmax_k Q(s, k, x_k(s))``; epsilon falls linearly from ``epsilon_initial`` to ``epsilon_final``
    over the first ``epsilon_episodes`` episodes of each run (episodes are counted per run, so runs
    whose episodes end at different times anneal at their own pace). The chosen action's parameters
    are the actor's plus the OU noise of their slots (``ou_sigma = 1e-4`` on Platform: barely any);
    with ``random_params`` the parameters of a random (epsilon) choice are instead uniform in their
    bounds (Hausknecht & Stone 2016; MP-DQN's ``use_ornstein_noise=False``).

    Args:
        runs: R.
        num_actions: K.
        width: the width of the all-actions parameter vector.
        low, high: ``[width]`` bounds of the parameters (for ``random_params``).
        epsilon_initial, epsilon_final: the schedule's ends in [0, 1] (MP-DQN: 1.0 and 0.01).
        epsilon_episodes: episodes of the linear schedule (MP-DQN: 1000).
        ou_theta, ou_sigma, ou_mu: the :class:`OrnsteinUhlenbeck` noise.
        random_params: uniform parameters on random choices.

    >>> ex = EpsilonOU(2, 3, 3, -torch.ones(3), torch.ones(3))
    >>> ex.epsilon().tolist()
    [1.0, 1.0]
    """

    low: Tensor
    high: Tensor
    episodes: Tensor

    def __init__(self, runs: int, num_actions: int, width: int, low: Tensor, high: Tensor, *,
                 epsilon_initial: float = 1.0, epsilon_final: float = 0.01, epsilon_episodes: int = 1000,
                 ou_theta: float = 0.15, ou_sigma: float = 1e-4, ou_mu: float = 0.0, random_params: bool = False):
        super().__init__()
        self.num_actions = integer("num_actions", num_actions, ge=1)
        self.epsilon_initial = number("epsilon_initial", epsilon_initial, ge=0, le=1)
        self.epsilon_final = number("epsilon_final", epsilon_final, ge=0, le=1)
        self.epsilon_episodes = integer("epsilon_episodes", epsilon_episodes, ge=0)
        self.random_params = bool(random_params)
        self.noise = OrnsteinUhlenbeck(runs, width, theta=ou_theta, sigma=ou_sigma, mu=ou_mu)
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32).reshape(width).clone())
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32).reshape(width).clone())
        self.register_buffer("episodes", torch.zeros(runs, dtype=torch.long))

    def epsilon(self) -> Tensor:
        """``[R]`` the current epsilon of every run."""
        if self.epsilon_episodes == 0:
            return torch.full(self.episodes.shape, self.epsilon_final, device=self.episodes.device)
        frac = (self.episodes.float() / self.epsilon_episodes).clamp(max=1.0)
        return self.epsilon_initial + (self.epsilon_final - self.epsilon_initial) * frac

    @torch.no_grad()
    def forward(self, q: Tensor, params: Tensor, owner_mask: Tensor,
                generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Choose: ``(action [R], params [R, width])`` from ``q [R, K]`` and the actor's ``params [R, width]``.

        Args:
            q: ``[R, K]`` values of the actions with the actor's parameters.
            params: ``[R, width]`` the actor's parameters of all actions.
            owner_mask: ``[K, width]`` float, 1 where a parameter belongs to an action.
            generator: the source of every draw.
        """
        runs = q.shape[0]
        explore = torch.rand(runs, generator=generator, device=q.device) < self.epsilon()
        random_action = torch.randint(0, self.num_actions, (runs,), generator=generator, device=q.device)
        action = torch.where(explore, random_action, q.argmax(dim=1))
        noise = self.noise.sample(generator)
        params = params.clone()
        if self.random_params:
            u = torch.rand(params.shape, generator=generator, device=params.device)
            uniform = self.low + u * (self.high - self.low)
            params = torch.where(explore.unsqueeze(1), uniform, params)
        params = params + noise * owner_mask[action]  # noise on the chosen action's slots only
        return action, params

    @torch.no_grad()
    def end_episodes(self, ended: Tensor) -> None:
        """Count the episodes that ended (``ended [R]`` bool): epsilon anneals per run."""
        self.episodes.add_(ended.long())
