"""Epsilon-greedy exploration for parameterized actions, with a linearly annealed epsilon."""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchparam.checks import Choice, Number, register_hparams
from torchparam.explore.base import SIGMA_FLOOR, Decision, Exploration, ExplorationModule, check_clamp
from torchparam.functional import LOGIT_CLAMP, boltzmann_logits, draw, epsilon_explore, run_index
from torchparam.spaces import ParamAction, ParamActionSpace

MODES = ("greedy", "softmax")


class EpsilonExplorer(ExplorationModule):
    """With probability epsilon a uniform action with uniform parameters; otherwise exploit.

    The parameterized epsilon-greedy baseline of Hausknecht & Stone (2016), "Deep reinforcement
    learning in parameterized action space" (ICLR), cited by Khamassi & Tzafestas (2016). Per run
    and decision t (counted from 0)::

        epsilon_t = eps_start + (eps_end - eps_start) * min(t / anneal_steps, 1)

    With probability epsilon_t the discrete action is uniform over the K actions and its parameters
    uniform within the action's bounds (``space.uniform_sample``, on the grid if there is one).
    Otherwise the action is ``argmax q`` (``mode="greedy"``; ties go to the first) or drawn from
    ``softmax(beta q)`` (``mode="softmax"``), with parameters ``theta`` (``sigma = 0``) or drawn from
    ``N(theta, sigma^2)`` (``sigma > 0``, floored at 0.1), clipped to the bounds. The recorded
    probabilities are the true mixture ``epsilon / K + (1 - epsilon) pi(a)``; the recorded width is
    the standard deviation of the distribution the parameters came from (the uniform's
    ``(high - low) / sqrt(12)`` after an exploratory draw, else sigma); the recorded beta is
    ``inf`` in greedy mode. H&S annealed over 10,000 updates; the default here suits 4000-step runs.

    Hyper-parameters are ``[R]`` buffers; the decision counter ``steps`` and the last epsilon
    ``epsilon`` are buffers too. Randomness comes only from the generator handed to :meth:`act`.

    Args:
        runs: R.
        num_actions, num_params: K and P of the action space.
        eps_start, eps_end: epsilon at decision 0 and after annealing, in [0, 1].
        anneal_steps: decisions over which epsilon goes from eps_start to eps_end (an integer >= 0).
        mode: ``"greedy"`` or ``"softmax"`` exploitation.
        beta: inverse temperature of the softmax mode (>= 0).
        sigma: Gaussian width of exploiting parameters (>= 0; 0 executes theta itself).
        clamp: upper bound on ``beta * Q``; ``None`` disables it.

    Raises:
        ConfigError: If a value is out of range (``clamp`` must be null or > 0); the message names the config key.

    >>> import torch
    >>> ex = EpsilonExplorer(runs=1, num_actions=4, num_params=1, eps_start=0.4, anneal_steps=0, eps_end=0.4)
    >>> ex(torch.ones(1, 1), torch.tensor([[0.0, 1.0, 0.0, 0.0]])).logits.softmax(-1)
    tensor([[0.1000, 0.7000, 0.1000, 0.1000]])
    """

    HPARAMS = {"eps_start": Number(ge=0, le=1), "eps_end": Number(ge=0, le=1), "beta": Number(ge=0),
               "sigma": Number(ge=0), "anneal_steps": Number(integer=True, ge=0)}
    eps_start: Tensor
    eps_end: Tensor
    beta: Tensor
    sigma: Tensor
    anneal_steps: Tensor
    steps: Tensor
    epsilon: Tensor

    def __init__(self, runs: int, num_actions: int, num_params: int, *, eps_start: float = 1.0,
                 eps_end: float = 0.1, anneal_steps: int = 1000, mode: str = "greedy", beta: float = 4.0,
                 sigma: float = 0.0, clamp: float | None = LOGIT_CLAMP):
        super().__init__()
        Choice(MODES)("explorer.mode", mode)
        self.clamp = check_clamp(clamp)
        register_hparams(self, runs, "explorer", eps_start=eps_start, eps_end=eps_end, beta=beta, sigma=sigma,
                         anneal_steps=anneal_steps)
        self.register_buffer("steps", torch.zeros((), dtype=torch.long))
        self.register_buffer("epsilon", self.eps_start.clone())  # the epsilon of the last decision
        self.num_actions, self.num_params, self.mode = num_actions, num_params, mode
        self.check_hparams()

    def epsilon_now(self) -> Tensor:
        """Epsilon of the next decision, ``[R]``."""
        t = self.steps.to(self.eps_start.dtype)
        frac = torch.where(self.anneal_steps > 0, (t / self.anneal_steps.clamp(min=1)).clamp(max=1.0),
                           torch.ones_like(self.anneal_steps))
        return self.eps_start + (self.eps_end - self.eps_start) * frac

    def _exploit_probs(self, q: Tensor) -> Tensor:
        if self.mode == "greedy":
            return torch.nn.functional.one_hot(q.argmax(dim=1), q.shape[1]).to(q.dtype)
        return torch.softmax(boltzmann_logits(q, self.beta.to(q.dtype), self.clamp), dim=1)

    def _beta(self) -> Tensor:
        return torch.full_like(self.beta, math.inf) if self.mode == "greedy" else self.beta

    def forward(self, obs: Tensor, q: Tensor) -> Exploration:
        self.check_q(q)
        eps = self.epsilon_now().to(q.dtype)[:, None]
        probs = eps / q.shape[1] + (1.0 - eps) * self._exploit_probs(q)
        sigma = self.sigma.view(-1, 1, 1).expand(-1, self.num_actions, self.num_params)
        return Exploration(probs.log(), sigma, self._beta())

    @torch.no_grad()
    def act(self, obs: Tensor, q: Tensor, theta: Tensor, space: ParamActionSpace,
            generator: torch.Generator | None) -> Decision:
        """Draw explore-or-exploit per run, then the action and its parameters (see the class docstring)."""
        self.check_q(q)
        runs, k, dev = q.shape[0], q.shape[1], q.device
        eps = self.epsilon_now()
        explore, uniform = epsilon_explore(eps.to(dev), k, generator)
        pi = self._exploit_probs(q)
        if self.mode == "greedy":
            exploit = q.argmax(dim=1)
        else:
            exploit = pi.div(draw("exponential", pi.shape, generator, dtype=pi.dtype, device=dev)).argmax(-1)
        action = torch.where(explore, uniform, exploit)
        centre = theta[run_index(runs, dev), action]
        random_param = space.uniform_sample(action, generator)
        sigma = self.sigma.to(centre.dtype)[:, None].expand_as(centre)
        gaussian = space.gaussian(action, centre, sigma.clamp(min=SIGMA_FLOOR), generator)
        exploit_param = torch.where(sigma > 0, gaussian, space.clip(action, centre))
        param = torch.where(explore[:, None], random_param, exploit_param)
        low, high = space.bounds_of(action)
        width = torch.where(explore[:, None], (high - low) / math.sqrt(12.0),
                            torch.where(sigma > 0, sigma.clamp(min=SIGMA_FLOOR), torch.zeros_like(sigma)))
        e = eps.to(pi.dtype)[:, None]
        probs = e / k + (1.0 - e) * pi
        self.epsilon.copy_(eps)
        self.steps.add_(1)
        return Decision(ParamAction(action, param), probs, width, self._beta(), centre)

    def stats(self) -> dict[str, Tensor]:
        return {"explore/epsilon": self.epsilon.clone()}
