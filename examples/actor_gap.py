"""How far a P-DQN actor stands below its own Q-head: a diagnosis of a checkpointed ``agent=pdqn`` run.

The greedy policy plays ``argmax_k Q(s, k, x_k(s))`` with the actor's parameters x(s). If Q rates other
parameters higher where the policy goes, the actor, not the critic, holds the score back: a gradient
rule stops on the nearest peak of Q in x, which ``agent.actor_search=M`` is meant to leave
(docs/DEEP.md). For every run this prints

- the **gap**: over states the greedy policy visits, how much more Q gives the best of ``--draws``
  uniform parameter draws than the actor's own parameters, for the action it takes (scaled reward);
- the greedy return and success of the actor, and of the same Q choosing as it acts among the actor's
  parameters and the draws;
- for both, the **calibration**: the mean Q the policy's choice gets at the first state of an episode
  against the mean discounted return that followed, in the learner's units (reward times
  ``agent.reward_scale``). Q far above the return is overestimation, and a search that ranks draws
  by such a Q follows its errors (``agent.twin_q``, ``agent.search_sigma``).

- the **ascent shares**: on minibatches of the run's replay, the size of the actor's gradient term
  and of its (weighted) search term, and the cosine between them: a search far smaller than the
  gradient, or pointing against it, cannot pull the actor off the gradient's peak (``agent.search_weight``).

    python -m torchparam.run experiment=bench_goal runs=3 hydra.run.dir=outputs/goal
    python examples/actor_gap.py outputs/goal --episodes 200 --draws 64
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

import torchparam.run  # noqa: F401  (registers the config schemas)
from torchparam.app import load_run as load_experiment
from torchparam.config import build
from torchparam.spaces import ParamAction


def load_run(run_dir: Path):
    """The config and the experiment of ``run_dir``, restored to its checkpoint, on the CPU."""
    cfg, exp = load_experiment(run_dir)  # the diagnosis draws and plays on the CPU, wherever the run was trained
    if not hasattr(exp.agent, "learner"):
        raise SystemExit(f"{run_dir} is not an agent=pdqn run")
    return cfg, exp


@torch.no_grad()
def draws_q(learner, obs: torch.Tensor, draws: int, generator: torch.Generator):
    """Q of the actor's parameters and of ``draws`` uniform all-actions vectors: ``[R, draws + 1, K]``."""
    s = learner.to_nets(learner.scale_obs(obs))  # [nets, R / nets, S]
    x = learner.actor(s).clamp(learner.param_low, learner.param_high)
    n, b, w = x.shape
    u = torch.rand(n, b, draws, w, generator=generator)
    candidates = torch.cat([x.unsqueeze(2), learner.param_low + u * (learner.param_high - learner.param_low)], 2)
    states = s.unsqueeze(2).expand(n, b, draws + 1, s.shape[-1])
    q = learner.q_values(learner.q, states.reshape(n, -1, s.shape[-1]), candidates.reshape(n, -1, w))
    return q.reshape(n * b, draws + 1, -1), candidates.reshape(n * b, draws + 1, w)


@torch.no_grad()
def ascent_shares(learner, batches: int, generator: torch.Generator) -> tuple[np.ndarray, ...]:
    """``[nets]`` mean norms of the actor's gradient term and its weighted search term over ``batches``
    replay minibatches (the update's rule and scale), and the mean cosine between the two."""
    grad, search, cosine = [], [], []
    for _ in range(batches):
        obs = learner.replay.sample(learner.batch_size, generator).obs
        x = learner.actor(obs)
        g = learner.gradient_ascent(obs, x).flatten(1)
        d = learner.search_ascent(obs, x, generator).flatten(1)
        grad.append(g.norm(dim=1))
        search.append(d.norm(dim=1))
        cosine.append(torch.nn.functional.cosine_similarity(g, d, dim=1))
    return tuple(torch.stack(v).mean(0).numpy() for v in (grad, search, cosine))


class SearchPolicy:
    """Greedy on Q over the actor's parameters and the draws, action by action; ``last_q`` its choice's Q."""

    def __init__(self, learner, draws: int, generator: torch.Generator):
        self.learner, self.draws, self.generator = learner, draws, generator
        self.last_q = torch.zeros(0)

    def __call__(self, obs: torch.Tensor) -> ParamAction:
        q, candidates = draws_q(self.learner, obs, self.draws, self.generator)
        best_q, best = q.max(dim=1)  # [R, K]
        action = best_q.argmax(dim=1)
        rows = torch.arange(obs.shape[0])
        self.last_q = best_q[rows, action]
        params = candidates[rows, best[rows, action]]  # the draw that is best for the chosen action
        return ParamAction(action, self.learner.env_params(action, params))


@torch.no_grad()
def actor_q(learner, obs: torch.Tensor, action: ParamAction) -> torch.Tensor:
    """``[R]`` Q of the executed action with the actor's parameters (the greedy policy's choice)."""
    s = learner.to_nets(learner.scale_obs(obs))
    x = learner.actor(s).clamp(learner.param_low, learner.param_high)
    q = learner.from_nets(learner.q_values(learner.q, s, x))
    return q.gather(1, action.action[:, None]).squeeze(1)


def play(policy, env, episodes: int, generator: torch.Generator, on_step=None, q_of=None,
         gamma: float = 1.0, reward_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``[R, episodes]`` returns of ``policy`` on ``env``, Q at every episode's first state (``q_of(obs,
    action) [R]``, NaN without it) and the scaled discounted return from there; ``on_step(obs, action)``
    sees every step."""
    runs = env.runs
    obs, returns = env.reset(generator), [[] for _ in range(runs)]
    first_q, discounted = [[] for _ in range(runs)], [[] for _ in range(runs)]
    start_q, rewards = [float("nan")] * runs, [[] for _ in range(runs)]
    while min(len(r) for r in returns) < episodes:
        action = policy(obs)
        if on_step is not None:
            on_step(obs, action)
        q = q_of(obs, action) if q_of is not None else None
        result = env.step(action, generator)
        ended = (result.terminated | result.truncated).tolist()
        for r in range(runs):
            if not rewards[r]:
                start_q[r] = float(q[r]) if q is not None else float("nan")
            rewards[r].append(float(result.reward[r]))
            if ended[r]:
                if len(first_q[r]) < episodes:
                    first_q[r].append(start_q[r])
                    discounted[r].append(reward_scale * sum(gamma ** t * x for t, x in enumerate(rewards[r])))
                rewards[r] = []
        for r, value in enumerate(result.info["episode_return"].tolist()):
            if value == value and len(returns[r]) < episodes:
                returns[r].append(value)
        obs = result.obs
    return np.array(returns), np.array(first_q), np.array(discounted)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=100, help="greedy episodes per run and policy")
    parser.add_argument("--draws", type=int, default=64, help="uniform parameter draws per state")
    parser.add_argument("--batches", type=int, default=20, help="replay minibatches for the ascent shares")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    for name in ("episodes", "draws", "batches"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    torch.set_num_threads(1)
    cfg, exp = load_run(args.run_dir)
    learner, runs = exp.agent.learner, exp.env.runs  # runs x sweep combinations
    success = cfg.evaluate.get("success_return")
    gaps: list[list[float]] = [[] for _ in range(runs)]
    gen = torch.Generator().manual_seed(args.seed)

    def record_gap(obs, action):
        q, _ = draws_q(learner, obs, args.draws, gen)
        k = action.action
        rows = torch.arange(obs.shape[0])
        gap = q[rows, 1:, k].max(dim=1).values - q[rows, 0, k]
        for r in range(runs):
            gaps[r].append(max(float(gap[r]), 0.0))

    env = lambda: build(cfg.env, runs=runs, device=torch.device("cpu"))  # noqa: E731
    units = dict(gamma=float(learner.gamma), reward_scale=float(exp.agent.reward_scale))
    actor, actor_first_q, actor_g = play(exp.agent.greedy, env(), args.episodes,
                                         torch.Generator().manual_seed(args.seed), record_gap,
                                         q_of=lambda o, a: actor_q(learner, o, a), **units)
    searcher = SearchPolicy(learner, args.draws, gen)
    search, search_first_q, search_g = play(searcher, env(), args.episodes, torch.Generator().manual_seed(args.seed),
                                            q_of=lambda o, a: searcher.last_q, **units)
    shares = ascent_shares(learner, args.batches, gen) if learner.actor_search and not learner.shared else None
    print(f"{args.run_dir} at step {exp.t}: {args.episodes} greedy episodes per run, {args.draws} draws per state")
    for r in range(runs):
        line = (f"run {r}: gap {np.mean(gaps[r]):.4f} (scaled reward; over {len(gaps[r])} states), "
                f"greedy return {actor[r].mean():.2f} with the actor, {search[r].mean():.2f} with the draws")
        if success is not None:
            line += (f"; success {np.mean(actor[r] >= success):.3f} and {np.mean(search[r] >= success):.3f}")
        print(line)
        print(f"       first-state Q against the discounted return (scaled): actor {actor_first_q[r].mean():.3f} "
              f"vs {actor_g[r].mean():.3f}, draws {search_first_q[r].mean():.3f} vs {search_g[r].mean():.3f}")
        if shares is not None:
            print(f"       actor's ascent over {args.batches} replay minibatches: gradient {shares[0][r]:.3g}, "
                  f"search {shares[1][r]:.3g} (x {learner.search_weight:g}), cosine {shares[2][r]:.3f}")


if __name__ == "__main__":
    main()
