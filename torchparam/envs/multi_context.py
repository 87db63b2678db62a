"""A multi-context engagement task: S people face the robot in turn, each with their own optimal action."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from torchparam.checks import choice, integer, number
from torchparam.envs.base import StepResult, TensorEnv, flag
from torchparam.envs.engagement import check_dynamics, check_reachable, engagement_step
from torchparam.envs.schedule import Schedule
from torchparam.errors import ConfigError
from torchparam.spaces import ParamAction, ParamActionSpace

OBSERVATIONS = ("onehot", "features")
CONTEXT_MODES = ("cycle", "random")


def default_tuples(contexts: int, num_actions: int, seed: int) -> list[list[tuple[int, float]]]:
    """Two optimal tuples per context, drawn once from ``torch.Generator().manual_seed(seed)``.

    Each context alternates between two different actions; the parameters are multiples of 10
    in [-80, 80].
    """
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(contexts):
        first = int(torch.randint(num_actions, (1,), generator=g))
        second = (first + 1 + int(torch.randint(max(num_actions - 1, 1), (1,), generator=g))) % num_actions
        params = (torch.randint(-8, 9, (2,), generator=g) * 10.0).tolist()
        out.append([(first, params[0]), (second, params[1])])
    return out


class MultiContextEngagement(TensorEnv):
    """S contexts (for example S people facing the robot), each with its own engagement and optimal tuple.

    The multi-state extension of the engagement task of Khamassi & Tzafestas (2016), "Active
    exploration in parameterized reinforcement learning", sec. 3 (the direction of the group's
    later multi-state work). Each context s keeps its own engagement E_s, which responds to the
    robot's action exactly as in :class:`~torchparam.envs.engagement.EngagementTask`, and its own
    schedule of optimal ``(action, parameter)`` tuples: context s cycles through its tuples every
    ``switch_period`` steps of the global clock, shifted by ``s * switch_period / S`` when
    ``stagger`` (so the contexts change at different times). Only the context facing the robot
    responds; the others keep their engagement until they return.

    Which context faces the robot: ``context_mode="cycle"``: context ``(t // context_period) mod S``
    (the same in every run); ``"random"``: the first context is uniform, and after every step, with
    probability ``context_prob``, a different context (uniform among the others) takes over, drawn
    per run from the generator.

    Observations: ``"onehot"``: ``[R, S]`` one-hot vectors of the context; ``"features"``: a fixed
    feature vector per context, ``[R, feature_dim]``, drawn once from N(0, 1) with ``feature_seed``,
    plus N(0, feature_noise^2) noise per step (from the generator) when ``feature_noise > 0``.

    ``info`` holds ``engagement`` (E of the context that was acted on, after the step), ``context``
    (that context, 0-based), ``context_action`` and ``context_param`` (its optimal tuple at that
    step), ``context_engagement`` (``[R, S]``, every context's E) and ``clipped``.

    Args:
        runs: R.
        contexts: S (>= 1).
        observation: ``"onehot"`` or ``"features"``.
        feature_dim: length of the feature vectors (``observation="features"``).
        feature_seed: seed of the feature vectors.
        feature_noise: standard deviation of the observation noise (>= 0).
        context_mode: ``"cycle"`` or ``"random"``.
        context_period: steps per context in cycle mode (>= 1).
        context_prob: per-step probability of a change in random mode, in [0, 1].
        switch_period: steps between changes of each context's optimal tuple (>= 1).
        stagger: shift context s's schedule by ``s * switch_period / S`` steps.
        alternate: per context, the tuples ``(action, param)`` it cycles through (a list of S lists);
            ``None`` draws two per context with :func:`default_tuples` and ``schedule_seed``.
        schedule_seed: seed of the drawn tuples.
        Other arguments are the engagement task's (see :class:`~torchparam.envs.engagement.EngagementTask`).

    Raises:
        ConfigError: a value is out of range; the message names the key, what was expected and what came.

    >>> env = MultiContextEngagement(runs=2, contexts=3)
    >>> env.reset().tolist()
    [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    """

    episodic = False  # never ends an episode

    def __init__(self, runs: int, *, contexts: int = 3, observation: str = "onehot", feature_dim: int = 8,
                 feature_seed: int = 0, feature_noise: float = 0.0, context_mode: str = "cycle",
                 context_period: int = 50, context_prob: float = 0.02, switch_period: int = 1000,
                 stagger: bool = True, alternate: Sequence[Any] | None = None, schedule_seed: int = 0,
                 reward: str = "paper", num_actions: int = 6, low: float = -100.0, high: float = 100.0,
                 e0: float = 5.0, e_min: float = 0.0, e_max: float = 10.0, eta_up: float = 0.1,
                 eta_down: float = 0.05, sigma_star: float = 10.0, lam: float = 0.7,
                 device: str | torch.device = "cpu"):
        runs = integer("runs", runs, ge=1)
        contexts = integer("env.contexts", contexts, ge=1)
        feature_dim = integer("env.feature_dim", feature_dim, ge=1)
        context_period = integer("env.context_period", context_period, ge=1)
        num_actions = integer("env.num_actions", num_actions, ge=1)
        observation = choice("env.observation", observation, OBSERVATIONS)
        context_mode = choice("env.context_mode", context_mode, CONTEXT_MODES)
        feature_seed = integer("env.feature_seed", feature_seed)
        feature_noise = number("env.feature_noise", feature_noise, ge=0)
        context_prob = number("env.context_prob", context_prob, ge=0, le=1)
        stagger = flag("env.stagger", stagger)
        schedule_seed = integer("env.schedule_seed", schedule_seed)
        self.dynamics = check_dynamics(e0, e_min, e_max, eta_up, eta_down, sigma_star, reward, lam)
        low = number("env.low", low)
        high = number("env.high", high, gt=low)
        switch_period = integer("env.switch_period", switch_period, ge=1)
        if alternate is None:
            tuples: Sequence[Any] = default_tuples(contexts, num_actions, schedule_seed)
        elif isinstance(alternate, Sequence) and not isinstance(alternate, str) and len(alternate) == contexts:
            tuples = list(alternate)
        else:
            got = f"{len(alternate)}" if isinstance(alternate, Sequence) and not isinstance(alternate, str) \
                else repr(alternate)
            raise ConfigError(f"env.alternate must be null or hold one list of (action, param) tuples per context "
                              f"({contexts}), got {got}")
        self.schedules = [Schedule.alternating(t, switch_period, num_actions, where=f"env.alternate[{s}]")
                          for s, t in enumerate(tuples)]
        drawn = " (drawn by default as multiples of 10 in [-80, 80]; set env.alternate)" if alternate is None else ""
        for s, schedule in enumerate(self.schedules):
            check_reachable(schedule, f"env.alternate[{s}]", low, high, drawn)
        self.offsets = [(s * switch_period) // contexts if stagger else 0 for s in range(contexts)]
        self.runs, self.contexts = runs, contexts
        self.device = torch.device(device)
        self.space = ParamActionSpace.uniform(num_actions, 1, low, high).to(self.device)
        self.observation, self.feature_noise = observation, float(feature_noise)
        self.context_mode, self.context_period, self.context_prob = context_mode, context_period, float(context_prob)
        self.reward_kind, self.lam = self.dynamics.reward, self.dynamics.lam
        self.e0, self.e_min, self.e_max = float(e0), self.dynamics.e_min, self.dynamics.e_max
        self.eta_up, self.eta_down = self.dynamics.eta_up, self.dynamics.eta_down
        self.sigma_star = self.dynamics.sigma_star
        if observation == "onehot":
            self.features = torch.eye(contexts, device=self.device)
        else:
            g = torch.Generator().manual_seed(feature_seed)
            self.features = torch.randn(contexts, feature_dim, generator=g).to(self.device)
        self.obs_dim = self.features.shape[1]
        self.engagement = torch.full((runs, contexts), self.e0, device=self.device)
        self.context = torch.zeros(runs, dtype=torch.long, device=self.device)
        self.t = 0

    def optimal_of(self, t: int) -> tuple[Tensor, Tensor]:
        """Every context's optimal action and parameter at step t, each ``[S]``."""
        pairs = [sched.at(t + off) for sched, off in zip(self.schedules, self.offsets)]
        return (torch.tensor([a for a, _ in pairs], device=self.device),
                torch.tensor([p for _, p in pairs], device=self.device))

    def _observe(self, generator: torch.Generator | None) -> Tensor:
        obs = self.features[self.context]
        if self.feature_noise > 0:
            noise = torch.randn(obs.shape, generator=generator, device=obs.device)
            obs = obs + self.feature_noise * noise
        return obs

    def _next_context(self, generator: torch.Generator | None) -> Tensor:
        if self.context_mode == "cycle":
            return torch.full_like(self.context, (self.t // self.context_period) % self.contexts)
        if self.contexts == 1:
            return self.context
        u = torch.rand(self.runs, generator=generator, device=self.device)
        shift = torch.randint(1, self.contexts, (self.runs,), generator=generator, device=self.device)
        return torch.where(u < self.context_prob, (self.context + shift) % self.contexts, self.context)

    def reset(self, generator: torch.Generator | None = None) -> Tensor:
        self.engagement = torch.full((self.runs, self.contexts), self.e0, device=self.device)
        self.t = 0
        if self.context_mode == "random":
            self.context = torch.randint(self.contexts, (self.runs,), generator=generator, device=self.device)
        else:
            self.context = torch.zeros(self.runs, dtype=torch.long, device=self.device)
        return self._observe(generator)

    def step(self, action: ParamAction, generator: torch.Generator | None = None) -> StepResult:
        self.space.check(action.action, action.param, self.runs)
        rows = torch.arange(self.runs, device=self.device)
        actions, params = self.optimal_of(self.t)
        s = self.context
        a_star, mu_star = actions[s], params[s]
        x = self.space.clip(action.action, action.param)[:, 0]
        clipped = (x != action.param[:, 0]).to(x.dtype)
        e = self.engagement[rows, s]
        e_next, reward = engagement_step(self.dynamics, e, action.action, x, a_star, mu_star)
        self.engagement = self.engagement.clone()
        self.engagement[rows, s] = e_next
        info = {"engagement": e_next, "context": s.clone(), "context_action": a_star, "context_param": mu_star,
                "context_engagement": self.engagement.clone(), "clipped": clipped}
        self.t += 1
        self.context = self._next_context(generator)
        obs = self._observe(generator)
        no = torch.zeros(self.runs, dtype=torch.bool, device=self.device)
        return StepResult(obs, reward, no, no, obs, info)

    def state_dict(self) -> dict[str, Tensor]:
        return {"engagement": self.engagement.clone(), "context": self.context.clone(), "t": torch.tensor(self.t)}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.engagement = state["engagement"].to(self.device).clone()
        self.context = state["context"].to(self.device).clone()
        self.t = int(state["t"])
