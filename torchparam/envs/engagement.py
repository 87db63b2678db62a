"""The paper's simulated human-robot engagement task, batched over R runs."""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torch import Tensor

from torchparam.envs.base import StepResult, TensorEnv
from torchparam.envs.schedule import Schedule
from torchparam.spaces import ParamAction, ParamActionSpace

#: Observation features of the single state: a constant 1 (tabular), or the authors' code's
#: vector [0 1 1 0 0] (a linear learner on it takes steps twice the nominal learning rate).
FEATURES = {"bias": [1.0], "tcds": [0.0, 1.0, 1.0, 0.0, 0.0]}
REWARDS = ("paper", "code")
PARAM_MODES = ("continuous", "grid")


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

    Args:
        runs: R.
        reward: ``"paper"`` or ``"code"``.
        params: ``"continuous"`` parameters or the ``"grid"`` of ``grid_points`` values.
        features: ``"bias"`` or ``"tcds"`` (see :data:`FEATURES`).
        switch_period: steps between switches of an alternating schedule.
        alternate: tuples ``(action, param)`` cycled every ``switch_period`` steps.
        schedule: explicit ``(start, action, param)`` entries; overrides ``alternate`` when given.
        Other arguments are the task's constants, named as in the paper.

    >>> env = EngagementTask(runs=3)
    >>> env.reset().shape
    torch.Size([3, 1])
    """

    def __init__(self, runs: int, *, reward: str = "paper", params: str = "continuous", grid_points: int = 41,
                 features: str = "bias", num_actions: int = 6, low: float = -100.0, high: float = 100.0,
                 e0: float = 5.0, e_min: float = 0.0, e_max: float = 10.0, eta_up: float = 0.1,
                 eta_down: float = 0.05, sigma_star: float = 10.0, lam: float = 0.7, switch_period: int = 1000,
                 alternate: Sequence[Any] = ({"action": "a2", "param": -50.0}, {"action": "a6", "param": 50.0}), schedule: Sequence[Any] | None = None,
                 device: str | torch.device = "cpu"):
        if reward not in REWARDS:
            raise ValueError(f"env.reward must be one of {list(REWARDS)}, got {reward!r}")
        if params not in PARAM_MODES:
            raise ValueError(f"env.params must be one of {list(PARAM_MODES)}, got {params!r}")
        if features not in FEATURES:
            raise ValueError(f"env.features must be one of {sorted(FEATURES)}, got {features!r}")
        if not e_min < e0 <= e_max or not e_min < e_max:
            raise ValueError(f"env: need e_min < e0 <= e_max, got e_min={e_min}, e0={e0}, e_max={e_max}")
        if not low < high:
            raise ValueError(f"env: need low < high, got low={low}, high={high}")
        if not isinstance(num_actions, int) or num_actions < 1:
            raise ValueError(f"env.num_actions must be a positive integer, got {num_actions!r}")
        if params == "grid" and grid_points < 2:
            raise ValueError(f"env.grid_points must be >= 2, got {grid_points}")
        if not 0.0 <= lam <= 1.0:
            raise ValueError(f"env.lam must lie in [0, 1], got {lam}")
        if eta_up < 0 or eta_down < 0:
            raise ValueError(f"env.eta_up and env.eta_down must be >= 0, got {eta_up}, {eta_down}")
        if sigma_star <= 0:
            raise ValueError(f"env.sigma_star must be > 0, got {sigma_star}")
        self.runs = runs
        self.device = torch.device(device)
        self.space = ParamActionSpace.uniform(num_actions, 1, low, high, grid_points if params == "grid" else None)
        self.space = self.space.to(self.device)
        if schedule:
            self.schedule = Schedule.explicit(schedule, num_actions)
        else:
            self.schedule = Schedule.alternating(alternate, switch_period, num_actions)
        self.reward_kind, self.lam = reward, lam
        self.e0, self.e_min, self.e_max = e0, e_min, e_max
        self.eta_up, self.eta_down, self.sigma_star = eta_up, eta_down, sigma_star
        self.feature = torch.tensor(FEATURES[features], device=self.device).expand(runs, -1)
        self.obs_dim = self.feature.shape[1]
        self.engagement = torch.full((runs,), e0, device=self.device)
        self.t = 0
        self._never = torch.zeros(runs, dtype=torch.bool, device=self.device)  # terminated = truncated: never

    def reset(self, generator: torch.Generator | None = None) -> Tensor:
        self.engagement = torch.full((self.runs,), self.e0, device=self.device)
        self.t = 0
        return self.feature

    def optimal(self, t: int) -> tuple[int, float]:
        """The optimal (0-based action, parameter) at step t."""
        return self.schedule.at(t)

    def reengagement(self, param: Tensor, mu_star: float) -> Tensor:
        """H(x) = 2 (exp(-(x - mu*)^2 / (2 sigma*^2)) - 0.5), in [-1, 1]."""
        d = param - mu_star
        return torch.exp(d.mul_(d).div_(-2.0 * self.sigma_star**2)).sub_(0.5).mul_(2.0)

    def step(self, action: ParamAction, generator: torch.Generator | None = None) -> StepResult:
        self.space.check(action.action, action.param, self.runs)
        result = self.respond(action, *self.schedule.at(self.t))
        self.t += 1
        return result

    def respond(self, action: ParamAction, a_star: int | Tensor, mu_star: float | Tensor) -> StepResult:
        """The human's response to ``action`` when ``(a_star, mu_star)`` is optimal: :meth:`step` without
        the checks and the clock (a compiled loop calls it with the schedule's values as tensors)."""
        x = self.space.clip(action.action, action.param)[:, 0]
        clipped = (x != action.param[:, 0]).to(x.dtype)  # out of bounds (or off the grid): counted, then clipped
        e = self.engagement
        h = self.reengagement(x, mu_star)
        gain_up = (self.e_max - e).mul_(self.eta_up)  # E' = E + gain_up H where H >= 0
        gain_down = (e - self.e_min).mul_(self.eta_down)  # E' = E + gain_down H where H < 0, E - gain_down on a miss
        hit = torch.where(h >= 0, gain_up, gain_down).mul_(h).add_(e)
        e_next = torch.where(action.action == a_star, hit, e - gain_down)
        if self.reward_kind == "paper":
            reward = (1.0 - self.lam) * e_next + self.lam * (e_next - e)
        else:
            mid = 0.5 * (self.e_min + self.e_max)
            reward = 0.3 * (e_next - mid) / mid + 0.7 * 2.0 * (e_next - e)
        self.engagement = e_next
        return StepResult(self.feature, reward, self._never, self._never, self.feature,
                          {"engagement": e_next, "clipped": clipped})

    def state_dict(self) -> dict[str, Tensor]:
        return {"engagement": self.engagement.clone(), "t": torch.tensor(self.t)}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.engagement = state["engagement"].to(self.device).clone()
        self.t = int(state["t"])

