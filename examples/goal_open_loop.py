"""What a fixed plan of actions can score on Goal from a chosen start: a probe of the task, no learning.

A trained agent may never score from some starts (``examples/goal_outcomes.py``: on the Goal preset,
none from the top tenth of the kick-off heights). Is that the agent or the task? This searches
open-loop plans, ``n`` kick-tos then a shot at the left or the right of the goal, by the
cross-entropy method: each plan is scored on a few noise seeds, the best few set the next
population. The best plan is then replayed on fresh seeds, so its success is not the search's own
luck. A plan found says the start can be won at least that often; none found says little, since a
policy that looks at the state can do better than any plan (docs/BENCHMARKS.md).

    python examples/goal_open_loop.py --start-y 12.5 13.5
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import gymnasium
import numpy as np

from torchparam.envs.goal import ACTION_NAMES, ENV_ID, GOAL_WIDTH, KICK_TO, PITCH_LENGTH, register_goal

#: A plan: (action, parameter) pairs; kick-to's parameter is its x (it aims at (x, x): gym-goal's quirk),
#: a shot's the height it aims at on the goal line.
Plan = list[tuple[int, float]]


def step_of(kind: int, value: float):
    """The Gymnasium action of one plan entry (the unused parameters zero)."""
    kick, left, right = np.zeros(2), np.zeros(1), np.zeros(1)
    [kick, left, right][kind][0] = value
    return kind, (kick, left, right)


def play(env: gymnasium.Env, start_y: float, plan: Plan, seeds: range) -> float:
    """The fraction of ``seeds`` (each a reset seed: the episode's noise) on which ``plan`` scores from ``start_y``."""
    goals = 0
    for seed in seeds:
        env.reset(seed=seed, options={"start_y": start_y})
        info: dict = {}
        for kind, value in plan:
            _, _, terminated, truncated, info = env.step(step_of(kind, value))
            if terminated or truncated:
                break
        goals += info.get("outcome") == "goal"
    return goals / len(seeds)


@dataclass
class Found:
    plan: Plan
    search_success: float  # on the search's seeds
    success: float  # replayed on fresh seeds


def plan_of(vector: np.ndarray, kicks: int, shot: int) -> Plan:
    """Kick-to targets clipped into [0, 40], then the shot's height clipped into the goal mouth."""
    plan: Plan = [(KICK_TO, float(np.clip(x, 0.0, PITCH_LENGTH))) for x in vector[:kicks]]
    return plan + [(shot, float(np.clip(vector[kicks], -GOAL_WIDTH / 2, GOAL_WIDTH / 2)))]


def search(env: gymnasium.Env, start_y: float, *, kicks: tuple[int, ...] = (2, 3, 4, 5), iterations: int = 8,
           population: int = 60, elite: int = 8, seeds: int = 2, check_seeds: int = 20,
           rng: np.random.Generator | None = None) -> Found:
    """The cross-entropy method over plans of each length in ``kicks`` and each shot; the best, replayed.

    Search seeds are ``0 .. seeds - 1``; the replay uses ``10_000 .. 10_000 + check_seeds - 1``.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    best: tuple[float, Plan] = (-1.0, [])
    for n in kicks:
        for shot in (1, 2):
            mean = np.concatenate([np.full(n, 10.0), [0.0]])
            sd = np.concatenate([np.full(n, 10.0), [GOAL_WIDTH / 3]])
            for _ in range(iterations):
                vectors = rng.normal(mean, sd, size=(population, n + 1))
                scores = np.array([play(env, start_y, plan_of(v, n, shot), range(seeds)) for v in vectors])
                top = vectors[np.argsort(-scores, kind="stable")[:elite]]
                mean, sd = top.mean(0), top.std(0) + 0.5
                if scores.max() > best[0]:
                    best = (float(scores.max()), plan_of(vectors[scores.argmax()], n, shot))
    return Found(best[1], best[0], play(env, start_y, best[1], range(10_000, 10_000 + check_seeds)))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--start-y", type=float, nargs="+", required=True, help="kick-off heights in [-15, 15]")
    parser.add_argument("--iterations", type=int, default=8)
    parser.add_argument("--population", type=int, default=60)
    parser.add_argument("--check-seeds", type=int, default=20, help="fresh noise seeds the best plan is replayed on")
    parser.add_argument("--seed", type=int, default=0, help="the search's own seed")
    args = parser.parse_args(argv)
    if min(args.iterations, args.population, args.check_seeds) < 1:
        raise SystemExit("--iterations, --population and --check-seeds must be >= 1")
    register_goal()
    env = gymnasium.make(ENV_ID).unwrapped  # no time limit wrapper needed: plans are at most 6 steps
    rng = np.random.default_rng(args.seed)
    for y in args.start_y:
        if not -15 <= y <= 15:
            raise SystemExit(f"--start-y must lie in [-15, 15], got {y}")
        found = search(env, y, iterations=args.iterations, population=args.population,
                       check_seeds=args.check_seeds, rng=rng)
        plan = ", ".join(f"{ACTION_NAMES[k]} {v:.1f}" for k, v in found.plan)
        print(f"start y {y:g}: best plan {plan}; success {found.search_success:.2f} on the search's seeds, "
              f"{found.success:.2f} on {args.check_seeds} fresh ones")


if __name__ == "__main__":
    main()
