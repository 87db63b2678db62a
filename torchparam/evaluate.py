"""Greedy evaluation of a trained agent: argmax Q with the actor's parameters, no exploration."""

from __future__ import annotations

import torch
from torch import Tensor

from torchparam.agent import ParamActorCritic
from torchparam.envs.base import TensorEnv
from torchparam.spaces import ParamAction


def greedy_action(agent: ParamActorCritic, obs: Tensor) -> ParamAction:
    """The greedy parameterized action of every run: ``argmax_a Q(s, a)`` with ``theta_a(s)``, clipped.

    Args:
        agent: the agent (its Q-head and actor).
        obs: ``[R, S]`` observations.

    Returns:
        A :class:`ParamAction` (``action [R]``, ``param [R, P]``).
    """
    x = agent.features(obs)
    action = agent.qhead(x).argmax(dim=1)
    theta = agent.actor(x)[torch.arange(obs.shape[0], device=obs.device), action]
    return ParamAction(action, agent.space.clip(action, theta))


@torch.no_grad()
def evaluate_greedy(agent: ParamActorCritic, env: TensorEnv, episodes: int, generator: torch.Generator | None = None,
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
    if agent.gamma.shape[0] != runs:
        raise ValueError(f"the agent has {agent.gamma.shape[0]} runs but the environment {runs}")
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
