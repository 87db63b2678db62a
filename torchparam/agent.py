"""The parameterized actor-critic: Q-learning over discrete actions, a CACLA-style actor and critic."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, NamedTuple

import torch
from torch import Tensor, nn

from torchparam.checks import Choice, Number, check_buffer, hparams_of, integer, number, register_hparams
from torchparam.errors import ConfigError
from torchparam.explore.base import Decision, ExplorationModule
from torchparam.functional import actor_step, q_learning_error, run_index, td_error
from torchparam.nets import ACTIVATIONS, GRADS, INITS, NORMALIZE, STEPS, Actor, Critic, QHead, RunNormalizer
from torchparam.spaces import ParamAction, ParamActionSpace

ACTOR_RULES = ("delta", "cacla")
THETA_BOUNDS = ("none", "tanh")
ACTOR_ERRORS = ("td", "q")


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
        gamma: discount, in [0, 1].
        alpha_q, alpha_critic, alpha_actor: learning rates (finite, >= 0).
        actor_rule: ``"delta"`` or ``"cacla"``.
        hidden: hidden layer sizes of all three networks; empty for linear (tabular) ones.
        activation: activation of hidden layers.
        init_scale: initial weight scale of hidden layers.
        theta_init: initial actor parameters: a number, or ``"uniform"`` (drawn within the bounds).
        grad: ``"auto"`` (closed-form steps for linear nets) or ``"autograd"``.
        generator: source of initial weights.
        init: initial weight scheme of every layer: ``"uniform"``, ``"normal"`` or ``"orthogonal"``
            (see :data:`torchparam.nets.INITS`).
        out_init_scale: initial weight scale of the output layers (0: the nets start at their offsets).
        normalize: ``"none"`` or ``"running"``: the three nets read the observation standardised by
            running per-run means and variances (:class:`~torchparam.nets.RunNormalizer`), updated at
            the end of every :meth:`update` with the observation acted on.
        theta_bound: ``"none"`` or ``"tanh"``: squash the actor's output into each action's bounds
            (observation-dependent theta(s) that cannot leave the bounds; see :class:`~torchparam.nets.Actor`).
        step: ``"plain"`` (``w += c dy/dw``) or ``"normalized"`` (each step scaled so that the output moves by
            c to first order, see :class:`~torchparam.nets.RunNet`): stable learning rates for MLPs.
        actor_error: the error that scales the actor's step: ``"td"``, the critic's
            delta = r + gamma V(s') - V(s) (the paper); or ``"q"``, the Q-learning error
            r + gamma max_b Q(s', b) - Q(s, a) of the executed action, whose baseline Q(s, a) is the
            value of that action under the current parameter noise, so the step compares the
            executed parameters with that action's own expectation (a multi-action refinement).

    >>> from torchparam.spaces import ParamActionSpace
    >>> agent = ParamActorCritic(2, 1, ParamActionSpace.uniform(6, 1, -100, 100), gamma=0.9,
    ...                          alpha_q=0.1, alpha_critic=0.1, alpha_actor=0.1)
    >>> agent.actor(torch.ones(2, 1)).shape
    torch.Size([2, 6, 1])
    """

    #: Per-run hyper-parameters: ``[R]`` buffer name -> check (see :mod:`torchparam.checks`); a sweep may set these.
    HPARAMS: ClassVar[dict[str, Number]] = {"gamma": Number(ge=0, le=1), "alpha_q": Number(ge=0),
                                            "alpha_critic": Number(ge=0), "alpha_actor": Number(ge=0)}
    gamma: Tensor
    alpha_q: Tensor
    alpha_critic: Tensor
    alpha_actor: Tensor

    def __init__(self, runs: int, obs_dim: int, space: ParamActionSpace, *, gamma: float = 0.7,
                 alpha_q: float = 0.6, alpha_critic: float = 0.6, alpha_actor: float = 0.6,
                 actor_rule: str = "delta", hidden: Sequence[int] = (), activation: str = "tanh",
                 init_scale: float = 1.0, theta_init: float | str = 0.0, grad: str = "auto",
                 generator: torch.Generator | None = None, init: str = "uniform", out_init_scale: float = 0.0,
                 normalize: str = "none", theta_bound: str = "none", actor_error: str = "td", step: str = "plain"):
        super().__init__()
        for name, value in (("init_scale", init_scale), ("out_init_scale", out_init_scale)):
            number(f"agent.{name}", value, ge=0)
        Choice(STEPS)("agent.step", step)
        Choice(INITS)("agent.init", init)
        Choice(tuple(sorted(ACTIVATIONS)))("agent.activation", activation)
        Choice(GRADS)("agent.grad", grad)
        for i, h in enumerate(hidden):
            integer(f"agent.hidden[{i}]", h, ge=1)
        Choice(ACTOR_ERRORS)("agent.actor_error", actor_error)
        Choice(NORMALIZE)("agent.normalize", normalize)
        Choice(THETA_BOUNDS)("agent.theta_bound", theta_bound)
        if theta_bound == "tanh" and space.grid is not None:
            raise ConfigError("agent.theta_bound=tanh needs continuous parameters, got a grid space")
        Choice(ACTOR_RULES)("agent.actor_rule", actor_rule)
        k, p = space.num_actions, space.num_params
        self.space, self.actor_rule, self.actor_error = space, actor_rule, actor_error
        # hyper-parameters are [R] buffers, so one process can run a different setting in every run
        register_hparams(self, runs, "agent", gamma=gamma, alpha_q=alpha_q, alpha_critic=alpha_critic,
                         alpha_actor=alpha_actor)
        net: dict[str, Any] = dict(hidden=tuple(hidden), activation=activation, init_scale=init_scale, grad=grad,
                                   generator=generator, init=init, out_init_scale=out_init_scale, step=step)
        self.qhead = QHead(runs, obs_dim, k, **net)
        self.critic = Critic(runs, obs_dim, **net)
        bounds = (space.low.cpu(), space.high.cpu()) if theta_bound == "tanh" else None
        self.actor = Actor(runs, obs_dim, k, p, offset=self._theta_offset(runs, theta_init, generator), bounds=bounds,
                           **net)
        self.normalizer = RunNormalizer(runs, obs_dim) if normalize == "running" else None
        self.check_hparams()

    def check_hparams(self) -> None:
        """Check every declared hyper-parameter buffer run by run (the constructor and a run-axis sweep call it).

        Raises:
            ConfigError: naming the key (``agent.NAME``), what was expected and the first bad run.
        """
        for name, check in hparams_of(self).items():
            check_buffer(f"agent.{name}", getattr(self, name), check)

    def _theta_offset(self, runs: int, theta_init: float | str, generator: torch.Generator | None) -> Tensor:
        low, high = self.space.low.cpu(), self.space.high.cpu()
        if theta_init == "uniform":
            u = torch.rand((runs, *low.shape), generator=generator)
            return (low + u * (high - low)).reshape(runs, -1)
        if isinstance(theta_init, str):
            raise ConfigError(f"agent.theta_init must be a number or 'uniform', got {theta_init!r}")
        return torch.full((runs, low.numel()), number("agent.theta_init", theta_init))

    def act(self, obs: Tensor, explorer: ExplorationModule,
            generator: torch.Generator | None) -> tuple[Decision, Tensor]:
        """Choose an action per run; returns the decision and the actor's ``theta`` [R, K, P] it used."""
        x = self.features(obs)
        theta = self.actor(x)
        return explorer.act(obs, self.qhead(x), theta, self.space, generator), theta

    def features(self, obs: Tensor) -> Tensor:
        """What the networks read: the observation, standardised when ``normalize="running"``."""
        return obs if self.normalizer is None else self.normalizer(obs)

    def update(self, obs: Tensor, action: ParamAction, reward: Tensor, next_obs: Tensor, terminated: Tensor,
               theta: Tensor | None = None, center: Tensor | None = None, truncated: Tensor | None = None) -> Update:
        """One online update of Q-head, critic and actor from a transition (no bootstrap where terminated).

        When ``next_obs`` is ``obs`` itself (a single-state task hands back the same tensor), the
        values at ``obs`` serve as the next values too.

        Args:
            theta: the actor's output at ``obs`` if already computed (saves a forward pass).
            center: ``theta`` of the executed actions ``[R, P]`` if already taken (``Decision.center``).
            truncated: where a time limit cut the episode; the online update bootstraps through it
                from ``next_obs`` anyway, so it is not needed (learners with returns use it).
        """
        rows = run_index(reward.shape[0], reward.device)
        same = next_obs is obs
        raw_obs, obs = obs, self.features(obs)
        next_obs = obs if same else self.features(next_obs)
        q = self.qhead(obs)
        next_q = q if same else self.qhead(next_obs)
        q_err = q_learning_error(reward, q, next_q, action.action, terminated, self.gamma)
        value = self.critic(obs)
        delta = td_error(reward, value, value if same else self.critic(next_obs), terminated, self.gamma)
        theta = self.actor(obs) if theta is None else theta
        center = theta[rows, action.action] if center is None else center
        error = delta if self.actor_error == "td" else q_err
        step = actor_step(error, action.param, center, self.alpha_actor, self.actor_rule)
        chosen = action.action.unsqueeze(1)  # steps on the executed action's outputs only
        params = chosen if theta.shape[2] == 1 else chosen * theta.shape[2] + torch.arange(theta.shape[2],
                                                                                            device=chosen.device)
        self.qhead.ascend_at(obs, chosen, (self.alpha_q * q_err).unsqueeze(1))
        self.critic.ascend(obs, self.alpha_critic * delta)
        self.actor.ascend_at(obs, params, step)
        if self.normalizer is not None:
            self.normalizer.update(raw_obs)
        return Update(q_err, delta, q, value)
