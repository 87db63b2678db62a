"""Greedy evaluation of a trained agent (argmax Q with the actor's parameters, no exploration), and its sink."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import Tensor

from torchparam.agent import ParamActorCritic
from torchparam.checks import Number, integer, optional
from torchparam.envs.base import TensorEnv
from torchparam.errors import CheckpointError, ConfigError
from torchparam.experiment import Experiment, Sink
from torchparam.spaces import ParamAction


def greedy_action(agent: Any, obs: Tensor) -> ParamAction:
    """The greedy parameterized action of every run: ``argmax_a Q(s, a)`` with ``theta_a(s)``, clipped.

    An agent with a ``greedy(obs)`` method (the deep learners) decides for itself.

    Args:
        agent: the agent (its Q-head and actor).
        obs: ``[R, S]`` observations.

    Returns:
        A :class:`ParamAction` (``action [R]``, ``param [R, P]``).
    """
    if hasattr(agent, "greedy"):
        return agent.greedy(obs)
    x = agent.features(obs)
    action = agent.qhead(x).argmax(dim=1)
    theta = agent.actor(x)[torch.arange(obs.shape[0], device=obs.device), action]
    return ParamAction(action, agent.space.clip(action, theta))


@torch.no_grad()
def evaluate_greedy(agent: Any, env: TensorEnv, episodes: int, generator: torch.Generator | None = None,
                    max_steps: int = 100_000) -> Tensor:
    """Returns of the first ``episodes`` greedy episodes of every run, ``[R, episodes]``.

    Run r of ``env`` is played by run r of the agent (its own networks), from a reset; the
    environment must end episodes (terminated or truncated) and reset itself, as every torchparam
    episodic environment does. The agent is not changed.

    Args:
        agent: a trained agent with the same run count as ``env``.
        env: a separate evaluation environment (it is reset here).
        episodes: episodes per run (>= 1).
        generator: the environment's source of noise.
        max_steps: a bound on the lockstep steps; runs that have not finished by then keep NaN.

    Raises:
        ValueError: ``episodes`` < 1, or the run counts differ.

    >>> from torchparam.envs.gym_adapter import platform
    >>> from torchparam.agent import ParamActorCritic
    >>> env = platform(2)
    >>> agent = ParamActorCritic(2, env.obs_dim, env.space)
    >>> evaluate_greedy(agent, env, episodes=3, generator=torch.Generator().manual_seed(0)).shape
    torch.Size([2, 3])
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    runs = env.runs
    agent_runs = agent.gamma.shape[0] if isinstance(agent, ParamActorCritic) else getattr(agent, "runs", runs)
    if agent_runs != runs:
        raise ValueError(f"the agent has {agent_runs} runs but the environment {runs}")
    obs = env.reset(generator)
    device = obs.device
    returns = torch.full((runs, episodes), float("nan"), dtype=torch.float64, device=device)
    running = torch.zeros(runs, dtype=torch.float64, device=device)
    done_count = torch.zeros(runs, dtype=torch.long, device=device)
    rows = torch.arange(runs, device=device)
    for _ in range(max_steps):
        if bool((done_count >= episodes).all()):
            break
        result = env.step(greedy_action(agent, obs), generator)
        running += result.reward.double()
        ended = (result.terminated | result.truncated) & (done_count < episodes)
        if bool(ended.any()):
            idx = rows[ended]
            returns[idx, done_count[idx]] = running[idx]
            done_count[idx] += 1
        running = torch.where(result.terminated | result.truncated, torch.zeros_like(running), running)
        obs = result.obs
    return returns


BEST_PREFIX = "best_policy."
#: the arrays of metrics.npz that a resumed GreedyEvaluation reads back (with every ``BEST_PREFIX`` one)
SAVED_KEYS = ("eval_step", "eval_greedy_return", "eval_greedy_success", "best_step", "best_score")


def is_saved_key(key: str) -> bool:
    """Whether ``key`` of metrics.npz belongs to the greedy evaluation (its curve and kept best policy)."""
    return key in SAVED_KEYS or key.startswith(BEST_PREFIX)


def policy_state_of(agent: Any) -> dict[str, Tensor]:
    """``agent.policy_state()``, or a :class:`ConfigError` for an agent that has none (``evaluate.keep_best``)."""
    if not (hasattr(agent, "policy_state") and hasattr(agent, "load_policy_state")):
        raise ConfigError(f"evaluate.keep_best keeps a deep agent's weights (agent=pdqn); "
                          f"{type(agent).__name__} has no policy_state")
    return agent.policy_state()


def load_best_policy(metrics: Any) -> dict[str, Tensor]:
    """The weights that ``evaluate.keep_best`` kept in a run's ``metrics.npz`` (a path, or its loaded arrays), for
    ``agent.load_policy_state``.

    Raises:
        CheckpointError: when the file holds none (a run without ``evaluate.keep_best``).
    """
    if isinstance(metrics, (str, bytes)) or hasattr(metrics, "__fspath__"):
        with np.load(metrics, allow_pickle=False) as saved:
            return load_best_policy({k: saved[k] for k in saved.files})
    state = {key[len(BEST_PREFIX):]: torch.from_numpy(np.array(value)) for key, value in metrics.items()
             if key.startswith(BEST_PREFIX)}
    if not state:
        raise CheckpointError("metrics.npz holds no best_policy.* weights: the run did not set evaluate.keep_best")
    return state


class GreedyEvaluation(Sink):
    """Greedy returns on a separate copy of the task: a learning curve every ``every`` steps and a final score.

    Each evaluation resets its own environment and draws from its own generator, seeded from the
    run's seed and the step, so the training run (its generator, its state) is untouched and a
    resumed run evaluates exactly as an uninterrupted one. At the end of a finished run every run
    plays ``final_episodes`` episodes; :attr:`results` then holds what ``summary.json`` reports.

    With ``keep_best`` the sink also keeps, per learner, a copy of the policy of its best curve point
    (by success with ``success_return``, else by return; the earliest of equal ones), as model selection
    on the curve's episodes does in deep RL: a late collapse then costs nothing. At the end that policy
    plays the same ``final_episodes`` (the same generator, so the same starts) for the ``best_greedy_*``
    results, beside the last policy's ``final_greedy_*``. Its weights go to ``metrics.npz``
    (``best_policy.<name>``, see :func:`load_best_policy`) with ``best_step`` and ``best_score`` ``[N]``,
    so a resumed run goes on from them. The choice is noisy (``episodes`` per point) and spends the
    curve's episodes, which the training step count does not hold.

    Args:
        make_env: builds the evaluation copy (R runs, the training task's config).
        seed: the run's seed.
        every: steps between curve points (0: no curve).
        episodes: episodes per run for each curve point.
        final_episodes: episodes per run at the end (0: none).
        success_return: an episode whose return reaches this counts as a success (null: not counted).
        max_steps: a bound on the lockstep steps of one evaluation.
        keep_best: keep the policy of the best curve point and score it at the end too (an agent with
            ``policy_state`` and ``load_policy_state``: ``agent=pdqn``; needs ``every``).
    """

    def __init__(self, make_env: Callable[[], TensorEnv], seed: int, every: int = 0, episodes: int = 50,
                 final_episodes: int = 1000, success_return: float | None = None, max_steps: int = 1_000_000,
                 keep_best: bool = False):
        self.every = integer("evaluate.every", every, ge=0)
        self.episodes = integer("evaluate.episodes", episodes, ge=1)
        self.final_episodes = integer("evaluate.final_episodes", final_episodes, ge=0)
        self.success_return = optional(Number(), "evaluate.success_return", success_return)
        self.max_steps = integer("evaluate.max_steps", max_steps, ge=1)
        if not isinstance(keep_best, bool):
            raise ConfigError(f"evaluate.keep_best must be true or false, got {keep_best!r}")
        if keep_best and not self.every:
            raise ConfigError("evaluate.keep_best chooses among the curve's points: it needs evaluate.every > 0, "
                              "got 0")
        self.keep_best = keep_best
        self.best_step: np.ndarray | None = None  # [N] the step of each learner's best point (-1: none yet)
        self.best_score: np.ndarray | None = None  # [N] its score
        self.best_policy: dict[str, Tensor] | None = None  # [N, ...] its weights
        self.make_env, self.seed = make_env, int(seed)
        self._env: TensorEnv | None = None
        self.curve_steps: list[int] = []
        self.curve: list[np.ndarray] = []  # [R] mean greedy return of each point
        self.curve_success: list[np.ndarray] = []  # [R] fraction of successes of each point (with success_return)
        self.results: dict[str, Any] = {}

    def _returns(self, exp: Experiment, episodes: int) -> Tensor:
        if self._env is None:
            self._env = self.make_env()
        # on the run's device, where the greedy episodes draw (the native Platform's noise on a GPU)
        generator = torch.Generator(device=exp.generator.device).manual_seed((self.seed * 1_000_003 + exp.t) % 2**63)
        return evaluate_greedy(exp.agent, self._env, episodes, generator, max_steps=self.max_steps)

    def on_steps(self, exp: Experiment, t0: int, n: int) -> None:
        if self.every and exp.t // self.every > t0 // self.every:
            returns = self._returns(exp, self.episodes)
            self.curve_steps.append(exp.t)
            self.curve.append(returns.nanmean(1).float().cpu().numpy())
            success = ""
            if self.success_return is not None:  # Goal's target is the success rate: show it as the run goes
                self.curve_success.append(self._success(returns).astype(np.float32))
                success = f", success {float(np.mean(self.curve_success[-1])):.3f}"
            if self.keep_best:
                self._keep_best(exp)
            logging.getLogger("torchparam").info("step %d: greedy return %.3f (mean of %d runs, %d episodes each)%s",
                                                 exp.t, float(np.nanmean(self.curve[-1])), len(self.curve[-1]),
                                                 self.episodes, success)

    def _keep_best(self, exp: Experiment) -> None:
        """Copy the policy of every learner whose score at the newest curve point beats its best so far."""
        state = policy_state_of(exp.agent)
        nets = next(iter(state.values())).shape[0]
        per_run = self.curve_success[-1] if self.success_return is not None else self.curve[-1]
        score = np.nan_to_num(np.asarray(per_run, dtype=np.float64).reshape(nets, -1).mean(1), nan=-np.inf)
        if self.best_policy is None or self.best_score is None or self.best_step is None:
            self.best_policy, self.best_score = state, np.full(nets, -np.inf)
            self.best_step = np.full(nets, -1, dtype=np.int64)
        better = score > self.best_score
        if better.any():
            mask = torch.as_tensor(better)
            for key, value in state.items():
                kept = self.best_policy[key]
                kept[mask.to(kept.device)] = value[mask.to(value.device)]
            self.best_score = np.where(better, score, self.best_score)
            self.best_step = np.where(better, exp.t, self.best_step)

    def _success(self, returns: Tensor) -> np.ndarray:
        """``[R]`` the fraction of each run's episodes whose return reaches ``success_return``."""
        assert self.success_return is not None
        return (returns >= self.success_return).double().mean(1).cpu().numpy()

    def load(self, arrays: dict[str, np.ndarray], upto: int, runs: int | None = None) -> None:
        """Continue the curve of a resumed run from its ``metrics.npz`` (points up to step ``upto``).

        Raises :class:`CheckpointError` when the saved curve's arrays disagree in shape with each other or
        with ``runs``: a curve that is cut or stacked wrongly would fail later, when the metrics are saved.
        """
        if "eval_step" not in arrays:
            return
        steps = np.asarray(arrays["eval_step"])
        returns = np.asarray(arrays.get("eval_greedy_return", np.empty((0, 0))))
        if steps.ndim != 1 or returns.ndim != 2 or returns.shape[1] != steps.shape[0] or \
                (runs is not None and returns.shape[0] != runs):
            raise CheckpointError(f"metrics.npz: eval_greedy_return must be [{runs or 'R'}, {steps.shape[0]}] for "
                                  f"eval_step {list(steps.shape)}, got {list(returns.shape)}")
        saved = arrays.get("eval_greedy_success")
        if saved is not None and np.shape(saved) != returns.shape:
            raise CheckpointError(f"metrics.npz: eval_greedy_success must be {list(returns.shape)} as "
                                  f"eval_greedy_return, got {list(np.shape(saved))}")
        keep = steps <= upto
        if self.keep_best and "best_step" in arrays:  # as saved: the resumed run reaches any later best again
            self.best_step = np.asarray(arrays["best_step"], dtype=np.int64)
            self.best_score = np.asarray(arrays["best_score"], dtype=np.float64)
            self.best_policy = load_best_policy(arrays)
        self.curve_steps = [int(s) for s in steps[keep]]
        self.curve = list(returns[:, keep].T)
        if self.success_return is not None:  # a run saved before the curve had successes: NaN for its points
            self.curve_success = (list(np.asarray(saved)[:, keep].T) if saved is not None
                                  else [np.full_like(c, np.nan) for c in self.curve])

    def arrays(self) -> dict[str, np.ndarray]:
        """The learning curve for ``metrics.npz``: ``eval_step`` ``[E]``, ``eval_greedy_return`` ``[R, E]`` (and
        ``eval_greedy_success`` ``[R, E]`` with ``success_return``)."""
        if not self.curve:
            return {}
        out: dict[str, np.ndarray] = {"eval_step": np.asarray(self.curve_steps, dtype=np.int64),
                                      "eval_greedy_return": np.stack(self.curve, 1).astype(np.float32)}
        if self.curve_success:
            out["eval_greedy_success"] = np.stack(self.curve_success, 1).astype(np.float32)
        if self.best_policy is not None and self.best_step is not None and self.best_score is not None:
            # best_score in float64: a resumed run compares its new points with exactly the score it kept
            out["best_step"], out["best_score"] = self.best_step.copy(), self.best_score.copy()
            out.update({BEST_PREFIX + key: value.cpu().numpy() for key, value in self.best_policy.items()})
        return out

    def on_end(self, exp: Experiment, status: str) -> None:
        self.results = {"env_steps": exp.t}
        if status != "ok" or not self.final_episodes:
            return
        per_run = self._score(exp, "final")
        self.results.update(final_greedy_episodes=self.final_episodes)
        if self.best_policy is not None and self.best_step is not None:
            self._score_best(exp, per_run.shape[0])

    def _score(self, exp: Experiment, policy: str) -> np.ndarray:
        """``{policy}_greedy_return`` (NaN, not inf, when no episode ended), its ``_per_run`` and
        ``_sd_over_runs`` and with ``success_return`` the same of the success, of the agent's policy now on
        the final episodes; returns ``[R]``. The sds are numpy's (ddof 0), as every ``*_sd_over_runs`` of
        the house (``torchparam.summary.mean_sd``); docs/BENCHMARKS.md's tables give the sample sd."""
        returns = self._returns(exp, self.final_episodes)
        per_run = returns.nanmean(1).cpu().numpy()
        mean = float(np.mean(per_run))
        self.results.update({f"{policy}_greedy_return": mean if math.isfinite(mean) else float("nan"),
                             f"{policy}_greedy_return_per_run": [float(x) for x in per_run],
                             f"{policy}_greedy_return_sd_over_runs": float(np.std(per_run))})
        if self.success_return is not None:
            success = self._success(returns)
            self.results.update({f"{policy}_greedy_success": float(np.mean(success)),
                                 f"{policy}_greedy_success_per_run": [float(x) for x in success],
                                 f"{policy}_greedy_success_sd_over_runs": float(np.std(success))})
        return per_run

    def _score_best(self, exp: Experiment, runs: int) -> None:
        """``best_greedy_*``: the kept policies on the final episodes' starts, the last policy put back after."""
        assert self.best_policy is not None and self.best_step is not None
        agent: Any = exp.agent
        last = policy_state_of(agent)
        agent.load_policy_state(self.best_policy)
        try:
            self._score(exp, "best")
        finally:
            agent.load_policy_state(last)
        self.results["best_step_per_run"] = [int(x) for x in np.repeat(self.best_step, runs // len(self.best_step))]
