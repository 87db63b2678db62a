"""Would the slowly averaged target networks make a better final policy than the trained ones?

A checkpointed ``agent=pdqn`` run keeps, beside its Q-head and actor, their Polyak-averaged targets
(``agent.tau_q``, ``agent.tau_actor``: Goal's preset averages the actor over about 1,000 updates). The
reported policy is the last online one, which moves with every minibatch; an average of the recent
weights is a standard way to take out that noise (Polyak averaging of the iterates; exponential moving
averages of weights in supervised learning). For every run this plays the same greedy episodes, with
the same evaluation seed, under three policies:

- ``online``: the trained Q-head and actor (the protocol's policy, ``final_greedy_*``);
- ``target``: both target networks;
- ``target actor``: the trained Q-head choosing the action, the target actor giving its parameters.

    python -m torchparam.run experiment=bench_goal runs=3 hydra.run.dir=outputs/goal
    python examples/target_policy.py outputs/goal --episodes 1000
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np
import torch

import torchparam.run  # noqa: F401  (registers the config schemas)
from torchparam.app import load_run
from torchparam.config import build
from torchparam.learners import evaluate_greedy


def policies(learner) -> dict[str, object]:
    """The three learners to play: online, both targets, and the target actor under the online Q-head."""
    target = copy.deepcopy(learner)
    target.q.load_state_dict(learner.q_target.state_dict())
    target.actor.load_state_dict(learner.actor_target.state_dict())
    target_actor = copy.deepcopy(learner)
    target_actor.actor.load_state_dict(learner.actor_target.state_dict())
    return {"online": learner, "target": target, "target actor": target_actor}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=1000, help="greedy episodes per run and policy")
    parser.add_argument("--seed", type=int, default=0, help="the evaluation seed, the same for every policy")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    torch.set_num_threads(1)
    cfg, exp = load_run(args.run_dir)
    if not hasattr(exp.agent, "learner"):
        raise SystemExit(f"{args.run_dir} is not an agent=pdqn run")
    runs, success = exp.env.runs, cfg.evaluate.get("success_return")  # runs x sweep combinations
    print(f"{args.run_dir} at step {exp.t}: {args.episodes} greedy episodes per run and policy, seed {args.seed}")
    scores: dict[str, np.ndarray] = {}
    for name, learner in policies(exp.agent.learner).items():
        env = build(cfg.env, runs=runs, device=torch.device("cpu"))
        returns = evaluate_greedy(learner, env, args.episodes, torch.Generator().manual_seed(args.seed)).numpy()
        score = (returns >= success).mean(1) if success is not None else returns.mean(1)
        scores[name] = score
        what = "success" if success is not None else "return"
        print(f"{name:>12}: {what} per run {np.round(score, 3).tolist()}, mean {score.mean():.3f}")
    for name in ("target", "target actor"):
        diff = scores[name] - scores["online"]
        print(f"{name} minus online: {np.round(diff, 3).tolist()}, mean {diff.mean():+.3f}")


if __name__ == "__main__":
    main()
