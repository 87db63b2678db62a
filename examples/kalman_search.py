"""Search the Kalman explorer's beta, phi and nu (its [R] buffers) on Figure 1C's task and the difficult task.

All settings x seeds run in one process on the run axis, in lockstep through the steps of
:class:`torchparam.experiment.Experiment` (act, env step, explorer observe, agent update), with the
default agent. For each setting: mean engagement on each task and how much the per-action widths
sigma_a = G(P_aa) move over a run (the mean over runs and actions of max_t - min_t).

Run from the checkout with the package importable (``pip install -e .`` or ``PYTHONPATH=.``):
``python examples/kalman_search.py --seeds 10``.
"""

from __future__ import annotations

import argparse
import itertools
import time
import warnings

import numpy as np
import torch

from torchparam.agent import ParamActorCritic
from torchparam.envs.engagement import EngagementTask
from torchparam.errors import ConfigError
from torchparam.explore.base import Transition
from torchparam.explore.kalman import KalmanExplorer

TASKS = {  # name: (alternating tuples, switch period, steps)
    "fig1c": ([("a2", -20.0), ("a6", 20.0)], 400, 2000),
    "difficult": ([("a2", -50.0), ("a6", 50.0)], 1000, 4000),
}


@torch.no_grad()
def simulate(settings: list[dict[str, float]], seeds: int, task: str, seed: int = 0) -> dict[str, np.ndarray]:
    """Engagement ``[settings, seeds, T]`` and per-action widths ``[settings, seeds, T, K]``."""
    alternate, period, steps = TASKS[task]
    runs = len(settings) * seeds
    generator = torch.Generator().manual_seed(seed)
    env = EngagementTask(runs, switch_period=period, alternate=alternate)
    agent = ParamActorCritic(runs, env.obs_dim, env.space, gamma=0.7, alpha_q=0.6, alpha_critic=0.6,
                             alpha_actor=0.6, generator=generator)
    explorer = KalmanExplorer(runs, env.space.num_actions, env.space.num_params, gamma=0.7, on_failure="repair")
    for key in ("beta", "phi", "nu"):
        getattr(explorer, key).copy_(torch.tensor([s[key] for s in settings]).repeat_interleave(seeds))
    explorer.check_hparams()  # the library's own checks of the values written in (beta >= 0, ...)
    eng, widths = torch.empty(runs, steps), torch.empty(runs, steps, env.space.num_actions)
    obs = env.reset(generator)
    for t in range(steps):
        decision, theta = agent.act(obs, explorer, generator)
        result = env.step(decision.action, generator)
        explorer.observe(Transition(obs, decision.action, result.reward, result.next_obs, result.terminated,
                                    result.truncated))
        agent.update(obs, decision.action, result.reward, result.next_obs, result.terminated, theta=theta)
        eng[:, t], widths[:, t] = result.info["engagement"], explorer.stats()["ktd/sigma"]
        obs = result.obs
    n = len(settings)
    return {"engagement": eng.view(n, seeds, steps).numpy(), "widths": widths.view(n, seeds, steps, -1).numpy()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--beta", default="1,4,10,50")
    parser.add_argument("--phi", default="0,7,10")
    parser.add_argument("--nu", default="65,650,6500")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    try:
        grid = {k: [float(v) for v in getattr(args, k).split(",")] for k in ("beta", "phi", "nu")}
    except ValueError as error:
        parser.error(f"--beta, --phi and --nu take comma-separated numbers: {error}")
    settings = [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())]
    start, results = time.time(), {}
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a repaired covariance warns; do not stop
        for task in TASKS:
            try:
                results[task] = simulate(settings, args.seeds, task, args.seed)
            except ConfigError as error:  # a grid value the library refuses, named by its key
                parser.error(str(error))
    print(f"{len(settings)} settings x {args.seeds} seeds: {time.time() - start:.0f} s")
    print("beta   phi   nu     | fig1c E  widths moved | difficult E  widths moved")
    for i, s in enumerate(settings):
        cells = []
        for task in TASKS:
            w = results[task]["widths"][i]
            cells.append(f"{results[task]['engagement'][i].mean():5.2f}  {(w.max(1) - w.min(1)).mean():5.2f}")
        print(f"{s['beta']:<6g} {s['phi']:<5g} {s['nu']:<6g} | " + " | ".join(cells))


if __name__ == "__main__":
    main()
