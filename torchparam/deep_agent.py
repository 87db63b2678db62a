"""The deep learner behind the loop's agent interface: multi-pass P-DQN that acts through any explorer."""

from __future__ import annotations

import copy
import inspect
import re
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from torchparam.agent import Update
from torchparam.checks import Number, number
from torchparam.errors import ConfigError
from torchparam.explore.base import Decision, ExplorationModule
from torchparam.functional import run_index, td_error
from torchparam.learners import Experience, PDQNLearner, priors
from torchparam.spaces import ParamAction, ParamActionSpace


def as_agent_key(message: str) -> str:
    """A learner's refusal that names one of its keywords, named as the config key ``agent.KEYWORD``.

    The learner is a library class and speaks of its own keywords (``n_step``); through ``agent=pdqn``
    the same value is ``agent.n_step`` on the command line.
    """
    match = re.match(r"[A-Za-z_]\w*", message)
    if match and match.group() in inspect.signature(PDQNLearner).parameters and match.group() != "runs":
        return f"agent.{message}"
    return message


class PDQNAgent(nn.Module):
    """Multi-pass P-DQN (:class:`~torchparam.learners.PDQNLearner`) as the loop's agent, exploring through an explorer.

    It offers what :class:`~torchparam.agent.ParamActorCritic` offers the loop (``act``, ``update``,
    ``greedy``, checkpointable state), so ``python -m torchparam.run agent=pdqn`` runs it with the
    same sinks, checkpoints, sweeps and dashboards, and with any exploration module: MP-DQN's
    epsilon-greedy + OU (``explorer=epsilon_ou``), the paper's meta-learning (``explorer=meta``,
    ``meta_state``) or fixed softmax/Gaussian noise (``explorer=fixed``). The explorer sees
    ``Q(s, k, x_k(s))`` of the multi-pass head and the actor's parameters ``x(s)`` as theta; each
    transition goes to the run's replay memory and every step makes ``updates_per_step`` minibatch
    updates (none before ``learning_starts``).

    Args:
        runs: R.
        obs_dim: S.
        space: the action space (``space.sizes``: how many parameters each action uses).
        generator: the source of the initial weights.
        obs_low, obs_high: observation bounds mapped to [-1, 1] (null: observations as they come).
        reward_scale: the factor on rewards before they are learned from (MP-DQN's Goal: 1/50); the
            recorded rewards and returns stay the task's own.
        prior: start the actor from a hand-crafted policy of :mod:`torchparam.learners.priors`
            (``mpdqn_goal``, ``mpdqn_platform``; null: from scratch).
        **learner: the keywords of :class:`~torchparam.learners.PDQNLearner` (its own exploration
            keywords are not used: the explorer explores).
    """

    #: no per-run hyper-parameter buffers: the learner's settings are shared by all runs
    HPARAMS: ClassVar[dict[str, Number]] = {}
    #: where ``**learner`` goes, and the keywords of it this class sets itself or leaves to the explorer
    FORWARDS_TO: ClassVar[type] = PDQNLearner
    EXPLORER_KEYS: ClassVar[tuple[str, ...]] = ("epsilon_initial", "epsilon_final", "epsilon_episodes", "ou_theta",
                                                "ou_sigma", "random_params")
    NOT_FORWARDED: ClassVar[tuple[str, ...]] = ("param_sizes", "obs_low", "obs_high", "reward_scale", "prior",
                                                *EXPLORER_KEYS)

    def __init__(self, runs: int, obs_dim: int, space: ParamActionSpace, *, generator: torch.Generator | None = None,
                 obs_low: Sequence[float] | None = None, obs_high: Sequence[float] | None = None,
                 reward_scale: float = 1.0, prior: str | None = None, **learner: Any):
        super().__init__()
        unused = sorted(set(learner) & set(self.EXPLORER_KEYS))
        if unused:
            raise ConfigError(f"agent: {unused} are the explorer's settings here (explorer=epsilon_ou)")
        bounds: dict[str, Any] = {}
        if obs_low is not None or obs_high is not None:
            if obs_low is None or obs_high is None or len(obs_low) != obs_dim or len(obs_high) != obs_dim:
                raise ConfigError(f"agent.obs_low and agent.obs_high must both be lists of {obs_dim} numbers, "
                                  f"got {obs_low!r} and {obs_high!r}")
            bounds = {"obs_low": torch.tensor(obs_low), "obs_high": torch.tensor(obs_high)}
        sizes = getattr(space, "sizes", None)
        try:
            self.learner = PDQNLearner(runs, obs_dim, space, param_sizes=sizes, generator=generator, **bounds,
                                       **learner)
        except ConfigError as error:
            raise ConfigError(as_agent_key(str(error))) from None
        self.space, self.runs = space, runs
        self.reward_scale = number("agent.reward_scale", reward_scale, gt=0)
        if prior is not None:
            weight, bias = priors.prior(prior, obs_dim, self.learner.last_params.shape[1])
            if not bool((space.low == -1).all() and (space.high == 1).all()):  # the priors speak [-1, 1]
                ranges = [[lo, hi] for lo, hi in zip(space.low.flatten().tolist(), space.high.flatten().tolist())]
                raise ConfigError(f"agent.prior={prior} is written for parameters on [-1, 1] (env.rescale=true), "
                                  f"got bounds {ranges}")
            self.learner.set_initial_params(bias, weight)
        self._scratch: tuple[Tensor, Tensor] | None = None
        self._generator: torch.Generator | None = None  # the loop's, handed to act: minibatches draw from it

    def episode_settings(self) -> list[tuple[str, str]]:
        """As :meth:`ExplorationModule.episode_settings`: MP-DQN's Monte-Carlo mix needs episodes that end."""
        if self.learner.beta > 0:
            return [(f"agent.beta={self.learner.beta}", "no Monte-Carlo return would ever be complete to mix in; "
                     "set agent.beta=0")]
        return []

    def check_hparams(self) -> None:
        """Nothing per run to check (the learner checks its settings when built)."""

    def _decide(self, obs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``q [R, K]``, the all-actions parameters ``[R, W]`` and theta ``[R, K, P]`` of the actor at ``obs``."""
        lr = self.learner
        s = lr.to_nets(lr.scale_obs(obs))
        params = lr.actor(s)
        q = lr.from_nets(lr.q_values(lr.q, s, params))
        params = lr.from_nets(params).clamp(min=lr.param_low, max=lr.param_high)
        k = self.space.num_actions
        gathered = params[:, lr.slot_index]  # [R, K, P]
        theta = torch.where(lr.slot_used, gathered, lr.pad_value.to(params.dtype).expand(params.shape[0], k, -1))
        return q, params, theta

    @torch.no_grad()
    def act(self, obs: Tensor, explorer: ExplorationModule, generator: torch.Generator | None
            ) -> tuple[Decision, Tensor]:
        """Choose through the explorer; returns the decision and theta ``[R, K, P]``."""
        q, params, theta = self._decide(obs)
        self.learner.last_params.copy_(params)
        self._scratch = (q, params)
        self._generator = generator if isinstance(generator, torch.Generator) else None
        return explorer.act(obs, q, theta, self.space, generator), theta

    @torch.no_grad()
    def greedy(self, obs: Tensor) -> ParamAction:
        """``argmax_k Q(s, k, x_k(s))`` with the actor's parameters, clipped: no noise, nothing learned."""
        q, _, theta = self._decide(obs)
        action = q.argmax(dim=1)
        return ParamAction(action, self.space.clip(action, theta[run_index(obs.shape[0], obs.device), action]))

    def update(self, obs: Tensor, action: ParamAction, reward: Tensor, next_obs: Tensor, terminated: Tensor,
               theta: Tensor | None = None, center: Tensor | None = None, truncated: Tensor | None = None) -> Update:
        """Store the transition, make the minibatch updates; the executed action's TD error and values, for logs."""
        truncated = torch.zeros_like(terminated) if truncated is None else truncated
        lr = self.learner
        # Q is learned on the scaled reward, so the logged TD error is computed on it too (the learner's units)
        learned = reward * self.reward_scale if self.reward_scale != 1.0 else reward
        with torch.no_grad():
            q, _ = self._scratch if self._scratch is not None else self._decide(obs)[:2]
            q_sa = q[run_index(reward.shape[0], reward.device), action.action]
            s_next = lr.to_nets(lr.scale_obs(next_obs))
            next_q = lr.from_nets(lr.q_values(lr.q, s_next, lr.actor(s_next))).amax(-1)
            td = td_error(learned, q_sa, next_q, terminated, lr.gamma)
        lr.observe(Experience(obs, action.action, action.param, learned, next_obs, terminated, truncated))
        with torch.enable_grad():
            lr.update(self._generator)
        self._scratch = None
        return Update(td_error=td, q_error=td, q=q, value=q.amax(-1))

    def _policy_tensors(self) -> dict[str, Tensor]:
        """The live tensors of the greedy policy: the Q-head's and the actor's weights and the actor's fixed
        passthrough (a prior), each ``[N, ...]`` over the N learners; the Q-head's pass mask is structure."""
        lr = self.learner
        return {**{f"q.{key}": value for key, value in lr.q.named_parameters()},
                **{f"actor.{key}": value for key, value in lr.actor.named_parameters()},
                "actor.pass_weight": lr.actor.pass_weight, "actor.pass_bias": lr.actor.pass_bias}

    def policy_state(self) -> dict[str, Tensor]:
        """A copy of what the greedy policy is made of (target nets and optimizer left out), each tensor
        ``[N, ...]`` over the N learners (R, or 1 in shared mode): what ``evaluate.keep_best`` keeps."""
        return {key: value.detach().clone() for key, value in self._policy_tensors().items()}

    @torch.no_grad()
    def load_policy_state(self, state: Mapping[str, Tensor]) -> None:
        """Put a :meth:`policy_state` back (all of its keys, with their shapes), leaving the rest of the learner."""
        own = self._policy_tensors()
        unknown = sorted(set(state) - set(own))
        if unknown:
            raise ConfigError(f"policy state: {unknown} are not weights of this agent's Q-head or actor")
        for key, value in own.items():
            given = state.get(key)
            if given is None or tuple(given.shape) != tuple(value.shape):
                raise ConfigError(f"policy state: {key} must be a tensor of shape {list(value.shape)}, "
                                  f"got {None if given is None else list(given.shape)}")
        for key, value in own.items():
            value.copy_(state[key])

    def state_dict(self, *args: Any, **kwargs: Any) -> dict[str, Any]:  # type: ignore[override]
        return {"learner": self.learner.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any], strict: bool = True, assign: bool = False) -> Any:
        # a copy: torch.optim keeps the loaded step counters as they are, and another live agent's
        # would then be shared with this one (they advance in place)
        return self.learner.load_state_dict(copy.deepcopy(state["learner"]), strict=strict)
