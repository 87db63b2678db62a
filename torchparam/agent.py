"""The parameterized actor-critic: Q-learning over discrete actions, a CACLA-style actor and critic."""

from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
from torch import Tensor, nn

from torchparam.explore.base import Decision, ExplorationModule
from torchparam.functional import actor_step, one_hot_coefficient, q_learning_error, td_error
from torchparam.nets import Actor, Critic, QHead
from torchparam.spaces import ParamAction, ParamActionSpace

ACTOR_RULES = ("delta", "cacla")


class Update(NamedTuple):
    """The errors of one update and the values they came from (for logs and checks)."""

    q_error: Tensor
    td_error: Tensor
    q: Tensor  # [R, K] Q-values at obs before the update
    value: Tensor  # [R] V(obs) before the update


class ParamActorCritic(nn.Module):
    """Online parameterized actor-critic with a run axis (Khamassi & Tzafestas 2016, Algorithm 1).

    Per step and run: Q-learning on the executed discrete action (eq. 1); the critic's TD error
    delta = r + gamma V(s') - V(s) moves the critic by alpha_C delta dV/dw and the actor by
    alpha_A delta (x - theta_a) dtheta_a/dw (eq. 4, every step, after Caluwaerts et al. 2012), or,
    with ``actor_rule="cacla"``, by alpha_A (x - theta_a) dtheta_a/dw only when delta > 0
    (van Hasselt & Wiering 2007). All errors are computed before any weight moves.

    Args:
        runs: R.
        obs_dim: size of the observation vector.
        space: the parameterized action space.
        gamma: discount.
        alpha_q, alpha_critic, alpha_actor: learning rates.
        actor_rule: ``"delta"`` or ``"cacla"``.
        hidden: hidden layer sizes of all three networks; empty for linear (tabular) ones.
        activation: activation of hidden layers.
        init_scale: initial weight scale of hidden layers.
        theta_init: initial actor parameters: a number, or ``"uniform"`` (drawn within the bounds).
        grad: ``"auto"`` (closed-form steps for linear nets) or ``"autograd"``.
        generator: source of initial weights.

    >>> from torchparam.spaces import ParamActionSpace
    >>> agent = ParamActorCritic(2, 1, ParamActionSpace.uniform(6, 1, -100, 100), gamma=0.9,
    ...                          alpha_q=0.1, alpha_critic=0.1, alpha_actor=0.1)
    >>> agent.actor(torch.ones(2, 1)).shape
    torch.Size([2, 6, 1])
    """

    def __init__(self, runs: int, obs_dim: int, space: ParamActionSpace, *, gamma: float = 0.9,
                 alpha_q: float = 0.1, alpha_critic: float = 0.1, alpha_actor: float = 0.1,
                 actor_rule: str = "delta", hidden: Sequence[int] = (), activation: str = "tanh",
                 init_scale: float = 1.0, theta_init: float | str = 0.0, grad: str = "auto",
                 generator: torch.Generator | None = None):
        super().__init__()
        for name, value in (("alpha_q", alpha_q), ("alpha_critic", alpha_critic), ("alpha_actor", alpha_actor)):
            if value < 0:
                raise ValueError(f"agent.{name} must be >= 0, got {value}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"agent.gamma must lie in [0, 1], got {gamma}")
        if actor_rule not in ACTOR_RULES:
            raise ValueError(f"agent.actor_rule must be one of {list(ACTOR_RULES)}, got {actor_rule!r}")
        k, p = space.num_actions, space.num_params
        self.space, self.actor_rule = space, actor_rule
        # hyper-parameters are [R] buffers, so one process can run a different setting in every run
        for name, value in (("gamma", gamma), ("alpha_q", alpha_q), ("alpha_critic", alpha_critic),
                            ("alpha_actor", alpha_actor)):
            self.register_buffer(name, torch.full((runs,), float(value)))
        net = dict(hidden=tuple(hidden), activation=activation, init_scale=init_scale, grad=grad, generator=generator)
        self.qhead = QHead(runs, obs_dim, k, **net)
        self.critic = Critic(runs, obs_dim, **net)
        self.actor = Actor(runs, obs_dim, k, p, offset=self._theta_offset(runs, theta_init, generator), **net)

    def _theta_offset(self, runs: int, theta_init: float | str, generator: torch.Generator | None) -> Tensor:
        low, high = self.space.low.cpu(), self.space.high.cpu()
        if theta_init == "uniform":
            u = torch.rand((runs, *low.shape), generator=generator)
            return (low + u * (high - low)).reshape(runs, -1)
        if isinstance(theta_init, str):
            raise ValueError(f"agent.theta_init must be a number or 'uniform', got {theta_init!r}")
        return torch.full((runs, low.numel()), float(theta_init))

    def act(self, obs: Tensor, explorer: ExplorationModule, generator: torch.Generator | None) -> tuple[Decision, Tensor]:
        """Choose an action per run; returns the decision and the actor's ``theta`` [R, K, P] it used."""
        theta = self.actor(obs)
        return explorer.act(obs, self.qhead(obs), theta, self.space, generator), theta

    def update(self, obs: Tensor, action: ParamAction, reward: Tensor, next_obs: Tensor, terminated: Tensor,
               theta: Tensor | None = None) -> Update:
        """One online update of Q-head, critic and actor from a transition (no bootstrap where terminated).

        Args:
            theta: the actor's output at ``obs`` if already computed (saves a forward pass).
        """
        rows = torch.arange(reward.shape[0], device=reward.device)
        q, next_q = self.qhead(obs), self.qhead(next_obs)
        q_err = q_learning_error(reward, q, next_q, action.action, terminated, self.gamma)
        value = self.critic(obs)
        delta = td_error(reward, value, self.critic(next_obs), terminated, self.gamma)
        theta = self.actor(obs) if theta is None else theta
        step = actor_step(delta, action.param, theta[rows, action.action], self.alpha_actor, self.actor_rule)
        actor_coeff = torch.zeros_like(theta)
        actor_coeff[rows, action.action] = step
        self.qhead.ascend(obs, one_hot_coefficient(action.action, self.alpha_q * q_err, q.shape[1]))
        self.critic.ascend(obs, self.alpha_critic * delta)
        self.actor.ascend(obs, actor_coeff)
        return Update(q_err, delta, q, value)
