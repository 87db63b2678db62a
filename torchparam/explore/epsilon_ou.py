"""MP-DQN's exploration: epsilon-greedy annealed per episode, with Ornstein-Uhlenbeck noise on the parameters."""

from __future__ import annotations

from typing import ClassVar

import torch
from torch import Tensor

from torchparam.checks import Number, integer, number, register_hparams
from torchparam.explore.base import Decision, Exploration, ExplorationModule, Transition, episodic_schedule
from torchparam.functional import draw, epsilon_explore, epsilon_greedy_probs, linear_anneal, run_index
from torchparam.spaces import ParamAction, ParamActionSpace


class EpsilonOUExplorer(ExplorationModule):
    """Epsilon-greedy over the discrete actions, annealed per episode, plus Ornstein-Uhlenbeck parameter noise.

    The exploration of MP-DQN on Platform and Goal (Bester, James & Konidaris 2019; cycraig/MP-DQN
    ``agents/pdqn.py``, ``act`` and ``end_episode``; the OU process of ``agents/utils/noise.py``,
    unit time step): with probability epsilon the discrete action is uniform, otherwise
    ``argmax_k Q(s, k, x_k)``; epsilon falls linearly from ``epsilon_initial`` to ``epsilon_final``
    over each run's first ``epsilon_episodes`` episodes (or, with ``epsilon_steps > 0``, over its first
    ``epsilon_steps`` steps: on Goal, where a poor policy's episodes last one step, a schedule in
    episodes ends after a thousand steps). The executed parameters are the actor's
    theta of that action plus its slots of an OU process ``X <- X + ou_theta (0 - X) + ou_sigma N(0, I)``
    over every action's parameters (``ou_sigma = 1e-4`` on Platform: barely any), clipped to the
    bounds; with ``random_params`` those of a random (epsilon) choice are uniform instead (Hausknecht
    & Stone 2016). The same module as :class:`torchparam.learners.EpsilonOU`, behind the explorer
    interface, so the loop can compare it with the paper's meta-learning on the same agent.

    Args:
        runs: R.
        num_actions, num_params: K and P.
        epsilon_initial, epsilon_final: the schedule's ends, in [0, 1].
        epsilon_episodes: episodes of the linear schedule (>= 0).
        epsilon_steps: steps of the linear schedule instead, if > 0.
        ou_theta: mean reversion of the OU process, in (0, 1].
        ou_sigma: its noise scale (>= 0).
        random_params: uniform parameters on random choices.

    >>> ex = EpsilonOUExplorer(2, 3, 1, epsilon_initial=0.0, epsilon_final=0.0)
    >>> q, theta = torch.tensor([[0.0, 2.0, 1.0], [3.0, 0.0, 0.0]]), torch.zeros(2, 3, 1)
    >>> space = ParamActionSpace.uniform(3, 1, -1.0, 1.0)
    >>> ex.act(torch.ones(2, 1), q, theta, space, torch.Generator().manual_seed(0)).action.action.tolist()
    [1, 0]
    """

    HPARAMS: ClassVar[dict[str, Number]] = {"epsilon_initial": Number(ge=0, le=1), "epsilon_final": Number(ge=0, le=1),
                                            "ou_sigma": Number(ge=0)}
    epsilon_initial: Tensor
    epsilon_final: Tensor
    ou_sigma: Tensor
    episodes: Tensor
    steps: Tensor
    ou_state: Tensor

    def __init__(self, runs: int, num_actions: int, num_params: int, *, epsilon_initial: float = 1.0,
                 epsilon_final: float = 0.01, epsilon_episodes: int = 1000, epsilon_steps: int = 0,
                 ou_theta: float = 0.15, ou_sigma: float = 1e-4, random_params: bool = False):
        super().__init__()
        register_hparams(self, runs, "explorer", epsilon_initial=epsilon_initial, epsilon_final=epsilon_final,
                         ou_sigma=ou_sigma)
        self.epsilon_episodes = integer("explorer.epsilon_episodes", epsilon_episodes, ge=0)
        self.epsilon_steps = integer("explorer.epsilon_steps", epsilon_steps, ge=0)
        self.ou_theta = number("explorer.ou_theta", ou_theta, gt=0, le=1)
        if not isinstance(random_params, bool):
            raise ValueError(f"explorer.random_params must be true or false, got {random_params!r}")
        self.random_params = random_params
        self.register_buffer("episodes", torch.zeros(runs, dtype=torch.long))
        self.register_buffer("steps", torch.zeros(runs, dtype=torch.long))
        self.register_buffer("ou_state", torch.zeros(runs, num_actions, num_params))
        self.num_actions, self.num_params = num_actions, num_params
        self.check_hparams()

    def episode_settings(self) -> list[tuple[str, str]]:
        if self.epsilon_steps > 0:
            return []
        return episodic_schedule(self.epsilon_episodes, self.epsilon_initial, self.epsilon_final,
                                 steps_key="explorer.epsilon_steps")

    def epsilon_now(self) -> Tensor:
        """``[R]`` the epsilon of the next decision."""
        done, length = ((self.steps, self.epsilon_steps) if self.epsilon_steps > 0
                        else (self.episodes, self.epsilon_episodes))
        return linear_anneal(done, length, self.epsilon_initial, self.epsilon_final)

    def _probs(self, q: Tensor) -> Tensor:
        return epsilon_greedy_probs(q, self.epsilon_now())

    def forward(self, obs: Tensor, q: Tensor) -> Exploration:
        self.check_q(q)
        sigma = self.ou_sigma.view(-1, 1, 1).expand(-1, self.num_actions, self.num_params)
        return Exploration(self._probs(q).log(), sigma, torch.full_like(self.ou_sigma, float("inf")))

    @torch.no_grad()
    def act(self, obs: Tensor, q: Tensor, theta: Tensor, space: ParamActionSpace,
            generator: torch.Generator | None) -> Decision:
        """Explore or exploit per run, step the OU process, and perturb the chosen action's parameters."""
        self.check_q(q)
        runs, k, dev = q.shape[0], q.shape[1], q.device
        explore, random_action = epsilon_explore(self.epsilon_now().to(dev), k, generator)
        action = torch.where(explore, random_action, q.argmax(dim=1))
        noise = draw("normal", self.ou_state.shape, generator, device=dev, dtype=self.ou_state.dtype)
        self.ou_state = self.ou_state - self.ou_theta * self.ou_state + self.ou_sigma.view(-1, 1, 1) * noise
        rows = run_index(runs, dev)
        center = theta[rows, action]
        param = center
        if self.random_params:
            param = torch.where(explore[:, None], space.uniform_sample(action, generator), center)
        param = space.clip(action, param + self.ou_state[rows, action].to(param.dtype))
        sigma = self.ou_sigma.to(param.dtype)[:, None].expand_as(param)
        return Decision(ParamAction(action, param), self._probs(q), sigma, torch.full_like(self.ou_sigma, float("inf")),
                        center)

    @torch.no_grad()
    def observe(self, transition: Transition) -> None:
        """Count the steps and the episodes that ended: epsilon anneals per run."""
        self.episodes = self.episodes + (transition.terminated | transition.truncated).long()
        self.steps = self.steps + 1

    def stats(self) -> dict[str, Tensor]:
        return {"explore/epsilon": self.epsilon_now()}

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints from before the schedule in steps have no step counter; their schedule (in episodes,
        # the only one then) never reads it, so it starts at zero and the strict load still checks the rest
        if prefix + "episodes" in state_dict and prefix + "steps" not in state_dict:
            state_dict[prefix + "steps"] = torch.zeros_like(self.steps)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
