"""The paper's simulated human-robot engagement task, batched over R runs, and its dynamics as pure functions."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import torch
from torch import Tensor

from torchparam.checks import choice, integer, number
from torchparam.envs.base import StepResult, TensorEnv
from torchparam.envs.schedule import Schedule
from torchparam.errors import ConfigError
from torchparam.spaces import ParamAction, ParamActionSpace

#: Observation features of the single state: a constant 1 (tabular), or the authors' code's
#: vector [0 1 1 0 0] (a linear learner on it takes steps twice the nominal learning rate).
FEATURES = {"bias": [1.0], "tcds": [0.0, 1.0, 1.0, 0.0, 0.0]}
REWARDS = ("paper", "code")
PARAM_MODES = ("continuous", "grid")
#: The most grid points ``params="grid"`` accepts: every step snaps each parameter to the grid,
#: a cost linear in its size (10,001 points are a step of 0.02 on the paper's [-100, 100]).
MAX_GRID_POINTS = 10_001


class Dynamics(NamedTuple):
    """The constants of the engagement dynamics (Khamassi & Tzafestas 2016, sec. 3), named as in the paper.

    Attributes:
        e_min, e_max: the range of the engagement E.
        eta_up, eta_down: the rates at which E rises towards ``e_max`` and falls towards ``e_min``.
        sigma_star: the width of the re-engagement bump H around mu*.
        reward: ``"paper"`` or ``"code"`` (see :class:`EngagementTask`).
        lam: the weight of the change of E in the paper's reward.
    """

    e_min: float = 0.0
    e_max: float = 10.0
    eta_up: float = 0.1
    eta_down: float = 0.05
    sigma_star: float = 10.0
    reward: str = "paper"
    lam: float = 0.7


def check_dynamics(e0: Any, e_min: Any, e_max: Any, eta_up: Any, eta_down: Any, sigma_star: Any, reward: Any,
                   lam: Any) -> Dynamics:
    """The constants checked (each refusal names the ``env.`` key, what was expected and what came).

    E stays within ``[e_min, e_max]`` only for rates in ``[0, 1]``; ``e0`` must lie in ``(e_min, e_max]``.
    """
    e_min = number("env.e_min", e_min)
    e_max = number("env.e_max", e_max, gt=e_min)
    number("env.e0", e0, gt=e_min, le=e_max)
    if reward == "code" and e_min + e_max == 0:  # its reward divides by the middle of [e_min, e_max]
        raise ConfigError(f"env.reward=code divides by the middle of [env.e_min, env.e_max], which is 0 for "
                          f"[{e_min:g}, {e_max:g}]; shift the range or use env.reward=paper")
    return Dynamics(e_min, e_max, number("env.eta_up", eta_up, ge=0, le=1),
                    number("env.eta_down", eta_down, ge=0, le=1), number("env.sigma_star", sigma_star, gt=0),
                    choice("env.reward", reward, REWARDS), number("env.lam", lam, ge=0, le=1))


def check_reachable(schedule: Schedule, where: str, low: float, high: float, note: str = "") -> None:
    """Refuse an optimal parameter outside ``[env.low, env.high]``: no action could reach it, so the task
    could never be solved (``where[i]`` names the entry)."""
    for i, mu in enumerate(schedule.params):
        if not low <= mu <= high:
            raise ConfigError(f"{where}[{i}]'s optimal parameter must lie in [env.low, env.high] = [{low:g}, "
                              f"{high:g}], got {mu:g}{note}")


def reengagement(param: Tensor, mu_star: float | Tensor, sigma_star: float) -> Tensor:
    """H(x) = 2 (exp(-(x - mu*)^2 / (2 sigma*^2)) - 0.5), in [-1, 1]; ``param`` and the result ``[R]``."""
    d = param - mu_star
    return torch.exp(d.mul_(d).div_(-2.0 * sigma_star**2)).sub_(0.5).mul_(2.0)


def _check_target(name: str, x: int | float | Tensor, runs: int) -> None:
    if isinstance(x, Tensor) and x.shape not in ((), (runs,)):
        raise ValueError(f"{name} must be a number, a 0-d tensor or [{runs}], got shape {list(x.shape)}")


def engagement_step(dynamics: Dynamics, engagement: Tensor, action: Tensor, param: Tensor, a_star: int | Tensor,
                    mu_star: float | Tensor) -> tuple[Tensor, Tensor]:
    """One response of the virtual human: the next engagement E' and the reward, both ``[R]``.

    Only the optimal action ``a_star`` with a parameter near ``mu_star`` re-engages:
    E' = E + eta_up (e_max - E) H if H >= 0, E' = E - eta_down (e_min - E) H if H < 0, and any
    other action gives E' = E + eta_down (e_min - E). Pure: the inputs are left as they are.

    Args:
        dynamics: the task's constants.
        engagement: ``[R]`` E before the step.
        action: ``[R]`` the 0-based actions taken.
        param: ``[R]`` their (already clipped) parameters.
        a_star, mu_star: the optimal action and parameter: numbers, 0-d tensors, or ``[R]`` (one per run).

    Returns:
        ``(e_next, reward)``, each ``[R]``.

    Raises:
        ValueError: the shapes do not agree (the message names the argument).

    >>> e_next, reward = engagement_step(Dynamics(), torch.tensor([5.0, 5.0]), torch.tensor([1, 0]),
    ...                                  torch.tensor([-50.0, -50.0]), 1, -50.0)
    >>> e_next.tolist()
    [5.5, 4.75]
    """
    if engagement.ndim != 1:
        raise ValueError(f"engagement must be [R], got shape {list(engagement.shape)}")
    runs = engagement.shape[0]
    for name, x in (("action", action), ("param", param)):
        if x.shape != (runs,):
            raise ValueError(f"{name} must be [{runs}] like engagement, got shape {list(x.shape)}")
    _check_target("a_star", a_star, runs)
    _check_target("mu_star", mu_star, runs)
    e = engagement
    h = reengagement(param, mu_star, dynamics.sigma_star)
    gain_up = (dynamics.e_max - e).mul_(dynamics.eta_up)  # E' = E + gain_up H where H >= 0
    gain_down = (e - dynamics.e_min).mul_(dynamics.eta_down)  # E' = E + gain_down H where H < 0; a miss: E - gain_down
    hit = torch.where(h >= 0, gain_up, gain_down).mul_(h).add_(e)
    e_next = torch.where(action == a_star, hit, e - gain_down)
    return e_next, engagement_reward(dynamics, e, e_next)


def engagement_reward(dynamics: Dynamics, engagement: Tensor, e_next: Tensor) -> Tensor:
    """The reward of a step from E to E': ``"paper"``: (1 - lam) E' + lam (E' - E); ``"code"``:
    0.3 (E' - e_mid) / e_mid + 0.7 * 2 (E' - E), e_mid the middle of ``[e_min, e_max]``."""
    if dynamics.reward == "paper":
        return (1.0 - dynamics.lam) * e_next + dynamics.lam * (e_next - engagement)
    mid = 0.5 * (dynamics.e_min + dynamics.e_max)
    return 0.3 * (e_next - mid) / mid + 0.7 * 2.0 * (e_next - engagement)


class EngagementTask(TensorEnv):
    """A virtual human's engagement E in [e_min, e_max] responds to the robot's parameterized actions.

    Khamassi & Tzafestas (2016), "Active exploration in parameterized reinforcement learning", sec. 3.
    One state, K actions with one parameter each. Only the optimal action a* with a parameter near
    mu* re-engages: H(x) = 2 (exp(-(x - mu*)^2 / (2 sigma*^2)) - 0.5);
    E += eta_up (e_max - E) H if H >= 0, E -= eta_down (e_min - E) H if H < 0; any other action
    gives E += eta_down (e_min - E). The optimal tuple follows a :class:`Schedule`.

    Rewards: ``"paper"``: r = (1 - lam) E' + lam (E' - E); ``"code"`` (the authors' MATLAB code):
    r = 0.3 (E' - e_mid) / e_mid + 0.7 * 2 (E' - E), e_mid the middle of the range.

    Parameters outside ``[low, high]`` (or off the grid) are clipped (snapped) and counted in
    ``info["clipped"]`` (TensorBoard: ``env/clipped_fraction``).

    The task is a :class:`~torchparam.envs.base.ScheduledTask`: :meth:`step` is :meth:`respond` to
    ``optimal(t)`` followed by ``advance(1)``, so a compiled loop can run k responses in one call and
    then move the clock with ``advance(k)``. The dynamics themselves are :func:`engagement_step`.

    Args:
        runs: R.
        reward: ``"paper"`` or ``"code"``.
        params: ``"continuous"`` parameters or the ``"grid"`` of ``grid_points`` values.
        grid_points: an integer in ``[2, MAX_GRID_POINTS]`` (each step costs time linear in it).
        features: ``"bias"`` or ``"tcds"`` (see :data:`FEATURES`).
        switch_period: steps between switches of an alternating schedule.
        alternate: tuples ``(action, param)`` cycled every ``switch_period`` steps (checked even when
            ``schedule`` is given).
        schedule: ``None`` (follow ``alternate``) or a non-empty list of ``(start, action, param)``
            entries, starts integers from 0 on, strictly increasing; an empty list is refused.
        Other arguments are the task's constants, named as in the paper (see :func:`check_dynamics`).

    Raises:
        ConfigError: an argument that cannot work; the message names the key (``env.schedule[2].param``),
            what was expected and what came.

    >>> env = EngagementTask(runs=3)
    >>> env.reset().shape
    torch.Size([3, 1])
    """

    episodic = False  # never ends an episode

    def __init__(self, runs: int, *, reward: str = "paper", params: str = "continuous", grid_points: int = 41,
                 features: str = "bias", num_actions: int = 6, low: float = -100.0, high: float = 100.0,
                 e0: float = 5.0, e_min: float = 0.0, e_max: float = 10.0, eta_up: float = 0.1,
                 eta_down: float = 0.05, sigma_star: float = 10.0, lam: float = 0.7, switch_period: int = 1000,
                 alternate: Sequence[Any] = ({"action": "a2", "param": -50.0}, {"action": "a6", "param": 50.0}),
                 schedule: Sequence[Any] | None = None, device: str | torch.device = "cpu"):
        runs = integer("runs", runs, ge=1)
        params = choice("env.params", params, PARAM_MODES)
        features = choice("env.features", features, sorted(FEATURES))
        self.dynamics = check_dynamics(e0, e_min, e_max, eta_up, eta_down, sigma_star, reward, lam)
        low = number("env.low", low)
        high = number("env.high", high, gt=low)
        num_actions = integer("env.num_actions", num_actions, ge=1)
        grid_points = integer("env.grid_points", grid_points, ge=2, le=MAX_GRID_POINTS)
        alternating = Schedule.alternating(alternate, switch_period, num_actions)  # checked even when unused
        if schedule is None:
            self.schedule = alternating
        elif isinstance(schedule, Sequence) and not isinstance(schedule, str) and len(schedule):
            self.schedule = Schedule.explicit(schedule, num_actions)
        else:
            raise ConfigError("env.schedule must be null (alternate every env.switch_period steps) or a non-empty "
                              f"list of [start, action, param] entries, got {schedule!r}")
        check_reachable(self.schedule, "env.alternate" if schedule is None else "env.schedule", low, high)
        self.runs = runs
        self.device = torch.device(device)
        self.space = ParamActionSpace.uniform(num_actions, 1, low, high, grid_points if params == "grid" else None)
        self.space = self.space.to(self.device)
        self.reward_kind, self.lam = self.dynamics.reward, self.dynamics.lam
        self.e0, self.e_min, self.e_max = float(e0), self.dynamics.e_min, self.dynamics.e_max
        self.eta_up, self.eta_down = self.dynamics.eta_up, self.dynamics.eta_down
        self.sigma_star = self.dynamics.sigma_star
        self.feature = torch.tensor(FEATURES[features], device=self.device).expand(runs, -1)
        self.obs_dim = self.feature.shape[1]
        self.engagement = torch.full((runs,), self.e0, device=self.device)
        self.t = 0
        self._never = torch.zeros(runs, dtype=torch.bool, device=self.device)  # terminated = truncated: never

    def reset(self, generator: torch.Generator | None = None) -> Tensor:
        self.engagement = torch.full((self.runs,), self.e0, device=self.device)
        self.t = 0
        return self.feature

    def optimal(self, t: int) -> tuple[int, float]:
        """The optimal (0-based action, parameter) at step t (:class:`~torchparam.envs.base.ScheduledTask`)."""
        return self.schedule.at(t)

    def reengagement(self, param: Tensor, mu_star: float | Tensor) -> Tensor:
        """H(x) = 2 (exp(-(x - mu*)^2 / (2 sigma*^2)) - 0.5), in [-1, 1] (see :func:`reengagement`)."""
        return reengagement(param, mu_star, self.sigma_star)

    def step(self, action: ParamAction, generator: torch.Generator | None = None) -> StepResult:
        self.space.check(action.action, action.param, self.runs)
        result = self.respond(action, *self.schedule.at(self.t))
        self.advance(1)
        return result

    def respond(self, action: ParamAction, a_star: int | Tensor, mu_star: float | Tensor) -> StepResult:
        """The human's response to ``action`` when ``(a_star, mu_star)`` is optimal: :meth:`step` without
        the action checks and the clock (:class:`~torchparam.envs.base.ScheduledTask`; a compiled loop calls
        it with the schedule's values as tensors, then :meth:`advance`)."""
        x = self.space.clip(action.action, action.param)[:, 0]
        clipped = (x != action.param[:, 0]).to(x.dtype)  # out of bounds (or off the grid): counted, then clipped
        e_next, reward = engagement_step(self.dynamics, self.engagement, action.action, x, a_star, mu_star)
        self.engagement = e_next
        return StepResult(self.feature, reward, self._never, self._never, self.feature,
                          {"engagement": e_next, "clipped": clipped})

    def advance(self, k: int) -> None:
        """Move the clock on by ``k`` steps: what :meth:`step` does after :meth:`respond` (``k = 1``).

        Raises:
            ConfigError: ``k`` is not an integer >= 0.
        """
        self.t += integer("advance: k", k, ge=0)

    def state_dict(self) -> dict[str, Tensor]:
        return {"engagement": self.engagement.clone(), "t": torch.tensor(self.t)}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.engagement = state["engagement"].to(self.device).clone()
        self.t = int(state["t"])

