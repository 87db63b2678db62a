"""Search the meta-learning explorer's defaults on the difficult task, many settings x seeds in one process.

Every candidate setting gets ``--seeds`` runs on the run axis; all runs advance in lockstep through
the same steps as :class:`torchparam.experiment.Experiment` (act, env step, explorer observe, agent
update), with every hyper-parameter an ``[R]`` buffer set per run. Only engagement, beta and sigma
are kept. For each setting it reports, on the mean over its seeds, the check of the design card
(after every switch the mean sigma peaks within 200 steps at >= 1.5 x its level over the 50 steps
before, and falls back to <= half the peak over the phase's last 200 steps), how many groups of 10
seeds pass it, and the engagement.

Run from the checkout with the package importable (``pip install -e .`` or ``PYTHONPATH=.``), e.g.
``python examples/meta_search.py --grid 'reading=integrated;tau2=10,50;mu=0.05,0.2' --seeds 20``.

The search behind the defaults of ``conf/explorer/meta.yaml`` and ``conf/agent/actor_critic.yaml``
(difficult task, paper reward, 4000 steps; each line one process)::

    --stage coarse --seeds 4                       # meta only, old agent (gamma 0.9, rates 0.1)
    --stage joint --sample 3000 --seeds 4 --json joint.json      # meta and agent together
    --stage integrated --sample 3000 --seeds 4 --json integ.json
    --stage direct --sample 3000 --seeds 4 --json direct.json
    --confirm integ.json direct.json joint.json --take 40 --seeds 40 --seed 1   # fresh seeds
    --grid 'reading=integrated;sigma_zero=19,19.5,19.8;g=1,3,10;tau1=1,3;tau2=5,10,20;mu=0.1,0.2,0.5;b0=2,5,10;gamma=0.6,0.7,0.8;alpha_q=0.6;alpha_critic=0.6;alpha_actor=0.6' --seeds 10 --seed 2
    --grid 'reading=integrated;sigma_zero=19.5,19.8;g=3;tau1=1,3;tau2=10;mu=0.2,0.5;b0=5,10;gamma=0.7;alpha_q=0.6;alpha_critic=0.6;alpha_actor=0.6' --seeds 100 --seed 3
    --grid 'reading=integrated;sigma_zero=19.8;g=3;tau1=3;tau2=10;mu=0.2;b0=5;gamma=0.6,0.7,0.8;alpha_q=0.4,0.6,0.8;alpha_critic=0.4,0.6,0.8;alpha_actor=0.4,0.6,0.8' --seeds 40 --seed 4
"""  # noqa: E501

from __future__ import annotations

import argparse
import itertools
import json
import time
from typing import Any

import numpy as np
import torch

from torchparam.agent import ParamActorCritic
from torchparam.envs.engagement import EngagementTask
from torchparam.errors import ConfigError
from torchparam.explore.base import Transition
from torchparam.explore.meta import MetaExplorer

RESULT_KEYS = ("ok", "groups_ok", "min_rise", "max_fall", "mean_E", "sd_E", "end_E", "late_E")
EXPLORER_KEYS = ("tau1", "tau2", "mu", "b0", "slope", "g", "sigma_max", "sigma_zero")
AGENT_KEYS = ("gamma", "alpha_q", "alpha_critic", "alpha_actor")

#: Named grids (key -> values); every combination is one setting.
STAGES: dict[str, dict[str, list[Any]]] = {
    "coarse": {
        "reading": ["integrated", "direct"], "long_average": ["r_bar", "r"],
        "tau1": [1.0, 10.0], "tau2": [10.0, 50.0, 200.0], "mu": [0.05, 0.2, 1.0],
        "b0": [2.0, 5.0, 10.0], "g": [1.0, 10.0, 100.0], "sigma_zero": [1.0, 10.0, 19.0],
    },
    "joint": {  # meta and agent together (sample it with --sample N)
        "reading": ["integrated", "direct"], "long_average": ["r_bar", "r"],
        "tau1": [1.0, 5.0, 10.0], "tau2": [10.0, 50.0, 100.0, 200.0], "mu": [0.05, 0.2, 1.0],
        "b0": [2.0, 5.0, 10.0, 20.0], "g": [1.0, 10.0, 100.0], "sigma_zero": [1.0, 5.0, 10.0, 19.0],
        "gamma": [0.5, 0.7, 0.9], "alpha_q": [0.1, 0.3, 0.6], "alpha_critic": [0.1, 0.3, 0.6],
        "alpha_actor": [0.1, 0.3, 0.6],
    },
    "integrated": {  # refine the integrated reading around the joint stage's best
        "reading": ["integrated"], "long_average": ["r_bar", "r"], "sigma_zero": [15.0, 19.0, 19.5],
        "g": [0.3, 1.0, 3.0, 10.0], "tau1": [1.0, 5.0, 10.0], "tau2": [10.0, 20.0, 50.0],
        "mu": [0.05, 0.2, 1.0], "b0": [5.0, 10.0, 20.0], "gamma": [0.5, 0.7], "alpha_q": [0.3, 0.6],
        "alpha_critic": [0.3, 0.6], "alpha_actor": [0.3, 0.6],
    },
    "direct": {  # refine the direct reading (the paper's eq. 6) likewise
        "reading": ["direct"], "long_average": ["r_bar", "r"], "tau1": [1.0, 5.0, 10.0],
        "tau2": [50.0, 100.0, 200.0, 400.0], "mu": [0.2, 1.0, 5.0], "b0": [5.0, 10.0, 20.0],
        "g": [10.0, 100.0, 1000.0], "sigma_zero": [5.0, 10.0, 15.0, 19.0], "gamma": [0.5, 0.7],
        "alpha_q": [0.3, 0.6], "alpha_critic": [0.3, 0.6], "alpha_actor": [0.3, 0.6],
    },
}


#: the grid's words and the values each may take (the rest are numbers)
WORDS = {"reading": ("integrated", "direct"), "long_average": ("r_bar", "r")}


def parse_grid(text: str) -> dict[str, list[Any]]:
    """``'reading=integrated,direct;tau2=10,50'`` -> ``{'reading': [...], 'tau2': [10.0, 50.0]}``.

    A key that is not searched, a word that is not one of its values, or a value that is not a number is
    refused naming it (a typo was ignored, and an unknown reading silently ran as ``direct``)."""
    grid: dict[str, list[Any]] = {}
    known = sorted({*EXPLORER_KEYS, *AGENT_KEYS, *WORDS})
    for part in filter(None, text.split(";")):
        key, sep, values = part.partition("=")
        key = key.strip()
        if not sep or key not in known:
            raise SystemExit(f"--grid {part!r}: expected KEY=V1,V2 with KEY one of {known}")
        words = values.split(",")
        if key in WORDS:
            bad = [w for w in words if w not in WORDS[key]]
            if bad:
                raise SystemExit(f"--grid {key}: expected values among {list(WORDS[key])}, got {bad}")
            grid[key] = words
            continue
        try:
            grid[key] = [float(v) for v in words]
        except ValueError:
            raise SystemExit(f"--grid {key}: expected numbers, got {values!r}") from None
    return grid


def settings_of(grid: dict[str, list[Any]], sample: int = 0, seed: int = 0) -> list[dict[str, Any]]:
    """Every combination of the grid, or ``sample`` combinations drawn uniformly (without repeats)."""
    keys = list(grid)
    combos = list(itertools.product(*(grid[k] for k in keys)))
    if sample and sample < len(combos):
        pick = np.random.default_rng(seed).choice(len(combos), size=sample, replace=False)
        combos = [combos[i] for i in sorted(pick)]
    return [dict(zip(keys, combo)) for combo in combos]


@torch.no_grad()
def simulate(settings: list[dict[str, Any]], seeds: int, steps: int = 4000, switch_period: int = 1000,
             seed: int = 0) -> dict[str, np.ndarray]:
    """Run every setting with ``seeds`` runs; returns engagement, beta, sigma as ``[settings, seeds, T]``."""
    n = len(settings)
    runs = n * seeds
    generator = torch.Generator().manual_seed(seed)
    env = EngagementTask(runs, switch_period=switch_period)
    agent = ParamActorCritic(runs, env.obs_dim, env.space, generator=generator)
    explorer = MetaExplorer(runs, env.space.num_actions, env.space.num_params)

    def column(key: str, default: Any) -> torch.Tensor:
        return torch.tensor([s.get(key, default) for s in settings]).repeat_interleave(seeds)

    for key in EXPLORER_KEYS:
        getattr(explorer, key).copy_(column(key, getattr(explorer, key)[0].item()))
    explorer.integrated.copy_(torch.tensor([s.get("reading", "direct") == "integrated" for s in settings])
                              .repeat_interleave(seeds))
    explorer.filter_r.copy_(torch.tensor([s.get("long_average", "r_bar") == "r" for s in settings])
                            .repeat_interleave(seeds))
    for key in AGENT_KEYS:
        getattr(agent, key).copy_(column(key, getattr(agent, key)[0].item()))
    explorer.check_hparams()  # the library's own checks of the values written in (sigma_zero <= sigma_max, ...)
    agent.check_hparams()
    eng, beta, sigma = (torch.empty(runs, steps) for _ in range(3))
    dead = torch.zeros(runs, dtype=torch.bool)  # runs whose agent diverged (large alpha_actor * delta)
    obs = env.reset(generator)
    for t in range(steps):
        wild = ~(torch.isfinite(agent.actor(obs)).all(-1).all(-1) & torch.isfinite(agent.qhead(obs)).all(-1)
                 & torch.isfinite(agent.critic(obs))) | (agent.actor(obs).abs().amax((1, 2)) > 1e6)
        if bool(wild.any()):  # reset the diverged runs' weights (so NaN cannot spread) and disqualify them
            dead |= wild
            for p in agent.parameters():
                p[wild] = 0.0
        decision, theta = agent.act(obs, explorer, generator)
        result = env.step(decision.action, generator)
        explorer.observe(Transition(obs, decision.action, result.reward, result.next_obs, result.terminated,
                                    result.truncated))
        agent.update(obs, decision.action, result.reward, result.next_obs, result.terminated, theta=theta)
        eng[:, t], beta[:, t], sigma[:, t] = result.info["engagement"], decision.beta, decision.sigma[:, 0]
        obs = result.obs
    eng[dead] = float("nan")
    shape = (n, seeds, steps)
    return {"engagement": eng.view(shape).numpy(), "beta": beta.view(shape).numpy(),
            "sigma": sigma.view(shape).numpy()}


def check_sigma(sigma_mean: np.ndarray, switches: list[int], window: int = 200, before: int = 50) -> dict[str, Any]:
    """The design card's check on a mean-over-runs sigma trajectory ``[T]``."""
    rises, falls = [], []
    bounds = [*switches, len(sigma_mean)]
    for s, stop in zip(bounds[:-1], bounds[1:]):
        level = float(sigma_mean[s - before:s].mean())
        peak = float(sigma_mean[s:s + window].max())
        end = float(sigma_mean[stop - window:stop].mean())
        rises.append(peak / max(level, 1e-9))
        falls.append(end / max(peak, 1e-9))
    ok = all(r >= 1.5 for r in rises) and all(f <= 0.5 for f in falls)
    return {"ok": ok, "rise": rises, "fall": falls}


def evaluate(out: dict[str, np.ndarray], settings: list[dict[str, Any]], switch_period: int) -> list[dict[str, Any]]:
    steps = out["sigma"].shape[-1]
    switches = list(range(switch_period, steps, switch_period))
    rows = []
    for i, s in enumerate(settings):
        sig, eng = out["sigma"][i], out["engagement"][i]
        check = check_sigma(sig.mean(0), switches)
        groups = [check_sigma(sig[j:j + 10].mean(0), switches)["ok"] for j in range(0, sig.shape[0] - 9, 10)]
        ends = [float(eng[:, stop - 200:stop].mean()) for stop in [*switches, steps]]
        if np.isnan(eng).any():  # a diverged run disqualifies its setting
            check["ok"] = False
        rows.append({**s, "ok": check["ok"], "groups_ok": f"{sum(groups)}/{len(groups)}",
                     "min_rise": min(check["rise"]), "max_fall": max(check["fall"]),
                     "mean_E": float(eng.mean()), "sd_E": float(eng.mean(1).std()),
                     "end_E": ends, "late_E": float(eng[:, switch_period:].mean())})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stage", choices=sorted(STAGES))
    parser.add_argument("--grid", default="", help="key=v1,v2;key=... (added to / overriding the stage)")
    parser.add_argument("--sample", type=int, default=0, help="draw this many settings from the grid")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--switch-period", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--top", type=int, default=25)
    parser.add_argument("--chunk", type=int, default=400, help="settings per process pass (memory)")
    parser.add_argument("--json", default="", help="write every row to this file")
    parser.add_argument("--confirm", nargs="*", default=[],
                        help="re-run the best --take passing settings of these --json files (ignores the grid)")
    parser.add_argument("--take", type=int, default=40)
    args = parser.parse_args()
    if args.steps <= args.switch_period or args.seeds < 1:  # the scores read the widths after each switch
        parser.error(f"--steps must exceed --switch-period ({args.switch_period}) and --seeds be at least 1, got "
                     f"{args.steps} and {args.seeds}")
    torch.set_num_threads(1)
    grid = dict(STAGES[args.stage]) if args.stage else {}
    grid.update(parse_grid(args.grid))
    settings = settings_of(grid, args.sample, args.seed)
    if args.confirm:
        settings, grid = [], {}
        for path in args.confirm:
            with open(path) as f:
                old = sorted((r for r in json.load(f) if r["ok"]), key=lambda r: r["mean_E"], reverse=True)
            keys = [k for k in old[0] if k not in RESULT_KEYS]
            settings += [{k: r[k] for k in keys} for r in old[:args.take]]
            grid.update(dict.fromkeys(keys))
    start, rows = time.time(), []
    for c in range(0, len(settings), args.chunk):
        part = settings[c:c + args.chunk]
        try:
            curves = simulate(part, args.seeds, args.steps, args.switch_period, args.seed + c)
        except ConfigError as error:  # a value of the grid the library refuses, named by its key
            raise SystemExit(f"--grid: {error}") from None
        rows += evaluate(curves, part, args.switch_period)
    print(f"{len(settings)} settings x {args.seeds} seeds, {args.steps} steps: {time.time() - start:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    rows.sort(key=lambda r: (r["ok"], r["mean_E"]), reverse=True)
    print(f"{sum(r['ok'] for r in rows)} settings pass the check (on the mean over their {args.seeds} seeds)")
    for r in rows[:args.top]:
        keys = ", ".join(f"{k}={r[k]}" for k in grid)
        print(f"ok={int(r['ok'])} groups={r['groups_ok']} rise={r['min_rise']:.2f} fall={r['max_fall']:.2f} "
              f"E={r['mean_E']:.2f}+-{r['sd_E']:.2f} late={r['late_E']:.2f} "
              f"end={'/'.join(f'{e:.1f}' for e in r['end_E'])} | {keys}")


if __name__ == "__main__":
    main()
