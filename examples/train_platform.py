"""Learning curves on Platform: the deep actor-critic with meta_state, meta, epsilon-greedy and fixed exploration.

Each explorer trains ``--seeds`` independent runs on the run axis of one process (the experiment
``experiment=platform_EXPLORER``: the Gymnasium adapter on ``torchparam/Platform-v0``, parameters on
[-1, 1], MLP Q-head, actor and critic trained online by the delta-scaled steps). Every
``--eval-every`` steps each run plays ``--eval-episodes`` greedy episodes (argmax Q, theta(s), no
noise) on a separate copy of the environment. Results go to ``--out`` (``platform_curves.npz``,
``platform_results.json``) and the picture to ``--figure``.

Examples:
    python examples/train_platform.py --jobs 4 --steps 60000 --figure docs/img/platform_learning.png  # docs/PLATFORM.md
    python examples/train_platform.py --explorers meta --steps 2000 --seeds 2 agent.alpha_q=0.1
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from hydra import compose, initialize_config_dir

import torchparam.run  # noqa: F401  (registers the schemas and resolvers)
from torchparam.app import build_experiment
from torchparam.config import build
from torchparam.evaluate import evaluate_greedy

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def train(explorer: str, seeds: int, steps: int, eval_every: int, eval_episodes: int, seed: int,
          overrides: list[str]) -> dict:
    """Train one explorer's runs; returns its curve ``[R, evaluations]`` and timing."""
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=[f"experiment=platform_{explorer}", f"runs={seeds}", f"steps={steps}",
                                           f"seed={seed}", *overrides])
    exp = build_experiment(cfg)
    eval_env = build(cfg.env, runs=seeds, device=torch.device(cfg.device))
    eval_gen = torch.Generator().manual_seed(10_000 + seed)
    points, curve = [], []
    start = time.time()

    def evaluate() -> None:
        returns = evaluate_greedy(exp.agent, eval_env, eval_episodes, eval_gen)
        points.append(exp.t)
        curve.append(returns.mean(1).float().numpy())
        since = max(exp.t - eval_every, 0)
        recent = {k: exp.recorder.buffers[k][:, since:exp.t] for k in ("beta", "sigma", "episode_return")
                  if k in exp.recorder.buffers and exp.t > 0}
        extra = "  ".join(f"{k} {v.float().nanmean():.3f}" for k, v in recent.items())
        print(f"{explorer:8s} step {exp.t:7d}  greedy return {curve[-1].mean():.3f} +- {curve[-1].std():.3f}  "
              f"({time.time() - start:.0f} s)  train: {extra}", flush=True)

    evaluate()
    while exp.t < steps:
        exp.step()
        if exp.t % eval_every == 0 or exp.t == steps:
            evaluate()
    arrays = exp.recorder.arrays(exp.t)
    ep = arrays["episode_return"]
    return {"steps": np.array(points), "curve": np.stack(curve, 1), "wall_s": time.time() - start,
            "episodes": int(np.isfinite(ep).sum(1).mean()),
            "train_return_last": float(np.nanmean(ep[:, -max(steps // 10, 1):]))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--explorers", nargs="+", default=["meta_state", "meta", "epsilon", "fixed"])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=30_000)
    parser.add_argument("--eval-every", type=int, default=2_000)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=1, help="explorers trained in parallel processes")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 is fastest for these sizes)")
    parser.add_argument("--out", type=Path, default=Path("outputs/platform_learning"))
    parser.add_argument("--figure", type=Path, default=None, help="PNG of the curves (default: OUT/platform.png)")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for every explorer, e.g. agent.alpha_q=0.02")
    args = parser.parse_args()
    recipes = sorted(p.stem.removeprefix("platform_") for p in Path(CONF, "experiment").glob("platform_*.yaml"))
    unknown = [name for name in args.explorers if name not in recipes or name == "base"]
    if unknown:  # Hydra skips a missing optional recipe: the paper's task would train instead, without a word
        parser.error(f"--explorers {' '.join(unknown)}: no conf/experiment/platform_NAME.yaml; expected some of "
                     f"{[r for r in recipes if r != 'base']}")
    for name in ("seeds", "steps", "eval_every", "eval_episodes"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = [(name, args.seeds, args.steps, args.eval_every, args.eval_episodes, args.seed, args.overrides)
            for name in args.explorers]
    if args.jobs > 1:  # one process per explorer
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=torch.set_num_threads, initargs=(args.threads,)) as pool:
            results = dict(zip(args.explorers, pool.map(train, *zip(*jobs))))
    else:
        results = {job[0]: train(*job) for job in jobs}
    np.savez(args.out / "platform_curves.npz",
             **{f"{name}_{key}": r[key] for name, r in results.items() for key in ("steps", "curve")})
    table = {name: {"final_mean": float(r["curve"][:, -1].mean()),
                    "final_sd_over_seeds": float(r["curve"][:, -1].std()),
                    "best_mean": float(r["curve"].mean(0).max()), "final_per_seed": r["curve"][:, -1].tolist(),
                    "steps": args.steps, "seeds": args.seeds, "episodes_per_run": r["episodes"],
                    "train_return_last_10pct": r["train_return_last"], "wall_s": round(r["wall_s"], 1)}
             for name, r in results.items()}
    (args.out / "platform_results.json").write_text(json.dumps({"overrides": args.overrides, **table}, indent=2))
    print(json.dumps(table, indent=2))
    plot_curves(results, args, args.figure or args.out / "platform.png")


def plot_curves(results: dict, args: argparse.Namespace, path: Path) -> None:
    """Mean +- sd over seeds of every explorer's greedy return against training steps."""
    from torchparam import plots  # matplotlib with the Agg backend

    fig, ax = plots.plt.subplots(figsize=(8, 4))
    for i, (name, r) in enumerate(results.items()):
        mean, sd = r["curve"].mean(0), r["curve"].std(0)
        ax.fill_between(r["steps"], mean - sd, mean + sd, alpha=0.2, color=f"C{i}", lw=0)
        ax.plot(r["steps"], mean, color=f"C{i}", lw=1.5, label=f"{name} (final {mean[-1]:.2f} +- {sd[-1]:.2f})")
    ax.axhline(0.987, color="0.5", ls=":", lw=0.8, label="MP-DQN (0.987)")
    ax.axhline(0.9, color="0.7", ls="--", lw=0.8)
    ax.set(xlim=(0, args.steps), ylim=(0, 1.05), xlabel="training steps (macro actions)", ylabel="greedy return",
           title=f"Platform, {args.seeds} seeds, {args.eval_episodes} greedy episodes per point")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    plots.save(fig, path)

if __name__ == "__main__":
    main()
