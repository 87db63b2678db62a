"""Why a trained agent's greedy Goal episodes end as they do: the outcome of each, as the task reports it.

``final_greedy_success`` says how often a run scores; this says how the other episodes end (the keeper
catches the ball, it leaves the pitch, the 100 macro steps run out), after how many macro steps, with
which last action, how often the first action is already a shot, and the success by the start's one
random number, the player's height at the kick-off (``--bins`` bands of [-15, 15]). On the Goal preset
the failures gather at the starts near the top touchline, where the agent shoots at once and never
scores (docs/BENCHMARKS.md, "Where Goal's episodes are lost").

    python -m torchparam.run experiment=bench_goal runs=3 hydra.run.dir=outputs/goal
    python examples/goal_outcomes.py outputs/goal --episodes 1000
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

import torchparam.run  # noqa: F401  (registers the config schemas)
from torchparam.app import load_run
from torchparam.config import build
from torchparam.envs.goal import ACTION_NAMES, PITCH_WIDTH
from torchparam.envs.gym_adapter import GymAdapter
from torchparam.evaluate import greedy_action

OUTCOMES = ("goal", "caught", "out", "time_limit")


@dataclass
class Tally:
    """One run's episodes: outcome counts, macro steps per outcome, the last action of each failure."""

    outcomes: Counter = field(default_factory=Counter)
    steps: dict[str, list[int]] = field(default_factory=lambda: {o: [] for o in OUTCOMES})
    failure_last_action: Counter = field(default_factory=Counter)
    first_shot: int = 0   # episodes whose first action is a shot
    first_shot_goals: int = 0
    starts: list[tuple[float, bool]] = field(default_factory=list)  # (start height, scored)

    def add(self, outcome: str, actions: list[int], start_y: float) -> None:
        self.starts.append((start_y, outcome == "goal"))
        self.outcomes[outcome] += 1
        self.steps[outcome].append(len(actions))
        if outcome != "goal":
            self.failure_last_action[ACTION_NAMES[actions[-1]]] += 1
        if actions[0] != 0:
            self.first_shot += 1
            self.first_shot_goals += outcome == "goal"

    def by_start(self, bins: int) -> list[tuple[float, float, int, float]]:
        """``(low, high, episodes, success)`` for ``bins`` equal bands of the start height on [-15, 15]."""
        edges = np.linspace(-PITCH_WIDTH / 2, PITCH_WIDTH / 2, bins + 1)
        y = np.array([s[0] for s in self.starts])
        scored = np.array([s[1] for s in self.starts], dtype=float)
        band = np.clip(np.searchsorted(edges, y, side="right") - 1, 0, bins - 1)
        return [(float(edges[i]), float(edges[i + 1]), int((band == i).sum()),
                 float(scored[band == i].mean()) if (band == i).any() else float("nan")) for i in range(bins)]


def adapter_of(env) -> GymAdapter:
    """The Gymnasium adapter under ``env``'s wrappers (its ``last_info`` holds the task's outcomes)."""
    while not isinstance(env, GymAdapter):
        if not hasattr(env, "env"):
            raise SystemExit("the run's environment is not a Gymnasium task (env=gym env.id=torchparam/Goal-v0)")
        env = env.env
    return env


@torch.no_grad()
def tally(agent, env, episodes: int, generator: torch.Generator) -> list[Tally]:
    """Play ``episodes`` greedy episodes per run on ``env`` and tally how each ended."""
    adapter = adapter_of(env)
    runs = env.runs
    tallies = [Tally() for _ in range(runs)]
    actions: list[list[int]] = [[] for _ in range(runs)]
    done = np.zeros(runs, dtype=np.int64)
    obs = env.reset(generator)
    starts = list(adapter.vec.get_attr("start_y"))
    while (done < episodes).any():
        act = greedy_action(agent, obs)
        result = env.step(act, generator)
        ended = (result.terminated | result.truncated).cpu().numpy()
        final = adapter.last_info.get("final_info", {})
        for r in range(runs):
            actions[r].append(int(act.action[r]))
            if ended[r]:
                if done[r] < episodes:
                    tallies[r].add(str(final["outcome"][r]), actions[r], starts[r])
                    done[r] += 1
                actions[r] = []
        if ended.any():  # the ended copies were reset in the same step: their new starts
            starts = list(adapter.vec.get_attr("start_y"))
        obs = result.obs
    return tallies


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=1000, help="greedy episodes per run")
    parser.add_argument("--seed", type=int, default=0, help="seed of the evaluation copy's noise")
    parser.add_argument("--bins", type=int, default=10, help="bands of the start height for the success by start")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.bins < 1:
        raise SystemExit(f"--episodes and --bins must be >= 1, got {args.episodes} and {args.bins}")
    cfg, exp = load_run(args.run_dir)
    if cfg.env.get("id") != "torchparam/Goal-v0":
        raise SystemExit(f"{args.run_dir} did not train on torchparam/Goal-v0 (env.id: {cfg.env.get('id')!r})")
    env = build(cfg.env, runs=exp.env.runs, device=torch.device("cpu"))  # runs x sweep combinations
    tallies = tally(exp.agent, env, args.episodes, torch.Generator().manual_seed(args.seed))
    print(f"{args.run_dir} at step {exp.t}: {args.episodes} greedy episodes per run")
    for r, t in enumerate(tallies):
        parts = [f"{o} {t.outcomes[o] / args.episodes:.3f}"
                 + (f" ({np.mean(t.steps[o]):.1f} steps)" if t.steps[o] else "") for o in OUTCOMES]
        last = ", ".join(f"{name} {t.failure_last_action[name]}" for name in ACTION_NAMES)
        first = t.first_shot_goals / t.first_shot if t.first_shot else float("nan")
        print(f"run {r}: {', '.join(parts)}; failures' last action: {last}; "
              f"first action a shot in {t.first_shot / args.episodes:.3f}, of which {first:.3f} score")
        bands = ", ".join(f"[{lo:g}, {hi:g}) {rate:.2f}" for lo, hi, _, rate in t.by_start(args.bins))
        print(f"run {r} success by start height: {bands}")


if __name__ == "__main__":
    main()
