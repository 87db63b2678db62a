"""Train multi-pass P-DQN (torchparam.learners.PDQNLearner) on Platform: R seeds in lockstep, greedy learning curves.

R runs share one process on the run axis (independent networks, replay memories and draws) and
one ``GymAdapter`` of R copies of ``torchparam/Platform-v0`` with parameters on [-1, 1]. Every
``--eval-every`` steps each run plays ``--eval-episodes`` greedy episodes (argmax Q with x(s), no
noise) on a separate copy of the environment; at the end ``--final-episodes`` (1000, as MP-DQN).
The defaults are MP-DQN's Platform hyper-parameters (``run_platform_pdqn.py``); the actor learns
from scratch unless ``--initial-params`` gives MP-DQN's hand-crafted starting parameters.

Examples:
    python examples/train_deep.py --runs 3 --steps 200000                 # from scratch, seeds 0..2
    python examples/train_deep.py --runs 3 --steps 100000 --initial-params 3 10 400   # with MP-DQN's priors
    python examples/train_deep.py --runs 1 --steps 3000 --eval-every 1000 --final-episodes 20   # a smoke run
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

import torchparam  # noqa: F401  (registers torchparam/Platform-v0)
from torchparam.envs.gym_adapter import GymAdapter
from torchparam.learners import Experience, PDQNLearner, evaluate_greedy


def build(args: argparse.Namespace) -> tuple[GymAdapter, GymAdapter, PDQNLearner]:
    """The training and evaluation environments and the learner."""
    env = GymAdapter(args.runs, id=args.env, seed=args.seed * 1000, rescale=True)
    eval_env = GymAdapter(args.runs, id=args.env, seed=args.seed * 1000 + 500, rescale=True)
    obs_space = env.obs_layout.space
    bounds = {}
    if hasattr(obs_space, "low") and np.isfinite(obs_space.low).all() and np.isfinite(obs_space.high).all():
        bounds = {"obs_low": torch.as_tensor(obs_space.low), "obs_high": torch.as_tensor(obs_space.high)}
    learner = PDQNLearner(
        args.runs, env.obs_dim, env.space, param_sizes=env.layout.sizes, hidden=args.hidden,
        actor_hidden=args.actor_hidden, multipass=not args.single_pass, gamma=args.gamma, batch_size=args.batch_size,
        replay_capacity=args.replay, learning_starts=args.learning_starts, updates_per_step=args.updates_per_step,
        n_step=args.n_step, beta=args.beta, lr_q=args.lr_q, lr_actor=args.lr_actor, optimizer=args.optimizer,
        loss=args.loss, target_update=args.target_update, tau_q=args.tau_q, tau_actor=args.tau_actor,
        target_period=args.target_period, clip_grad=args.clip_grad, actor_rule=args.actor_rule,
        inverting_gradients=not args.no_inverting_gradients, epsilon_initial=args.epsilon_initial,
        epsilon_final=args.epsilon_final, epsilon_episodes=args.epsilon_episodes, ou_sigma=args.ou_sigma,
        random_params=args.random_params, generator=torch.Generator().manual_seed(args.seed), **bounds)
    if args.initial_params:
        low, high = env.native_space.low, env.native_space.high  # [K, P]; one parameter per action on Platform
        native = torch.tensor(args.initial_params, dtype=torch.float32)
        width = sum(env.layout.sizes)
        if native.numel() != width:
            raise SystemExit(f"--initial-params needs {width} numbers (one per parameter), got {native.numel()}")
        lo = torch.cat([low[k, :s] for k, s in enumerate(env.layout.sizes)])
        hi = torch.cat([high[k, :s] for k, s in enumerate(env.layout.sizes)])
        learner.set_initial_params(2 * (native - lo) / (hi - lo) - 1)
    return env, eval_env, learner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add = parser.add_argument
    add("--env", default="torchparam/Platform-v0")
    add("--runs", type=int, default=3, help="R independent runs (seeds) in lockstep")
    add("--seed", type=int, default=0)
    add("--steps", type=int, default=200_000, help="environment steps per run")
    add("--eval-every", type=int, default=10_000)
    add("--eval-episodes", type=int, default=100)
    add("--final-episodes", type=int, default=1000)
    add("--hidden", type=int, nargs="+", default=[128])
    add("--actor-hidden", type=int, nargs="+", default=[128])
    add("--single-pass", action="store_true", help="P-DQN's single pass instead of MP-DQN's K passes")
    add("--gamma", type=float, default=0.9)
    add("--batch-size", type=int, default=128)
    add("--replay", type=int, default=10_000)
    add("--learning-starts", type=int, default=500)
    add("--updates-per-step", type=int, default=1)
    add("--n-step", type=int, default=1)
    add("--beta", type=float, default=0.0, help="weight of the Monte-Carlo return in the target")
    add("--lr-q", type=float, default=1e-3)
    add("--lr-actor", type=float, default=1e-4)
    add("--optimizer", default="adam", choices=["adam", "sgd"])
    add("--loss", default="mse", choices=["mse", "huber"])
    add("--target-update", default="polyak", choices=["polyak", "hard"])
    add("--tau-q", type=float, default=0.1)
    add("--tau-actor", type=float, default=0.001)
    add("--target-period", type=int, default=1000)
    add("--clip-grad", type=float, default=10.0)
    add("--actor-rule", default="pdqn", choices=["pdqn", "cacla"])
    add("--no-inverting-gradients", action="store_true")
    add("--epsilon-initial", type=float, default=1.0)
    add("--epsilon-final", type=float, default=0.01)
    add("--epsilon-episodes", type=int, default=1000)
    add("--ou-sigma", type=float, default=1e-4)
    add("--random-params", action="store_true", help="uniform parameters on epsilon (random) choices")
    add("--initial-params", type=float, nargs="*", default=None,
        help="hand-crafted initial parameters in the env's units (MP-DQN's Platform: 3 10 400)")
    add("--threads", type=int, default=1)
    add("--out", type=Path, default=None, help="write results JSON here")
    args = parser.parse_args()
    for name in ("runs", "steps", "eval_every", "eval_episodes"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    torch.set_num_threads(args.threads)

    env, eval_env, learner = build(args)
    gen = torch.Generator().manual_seed(args.seed + 12345)
    eval_gen = torch.Generator().manual_seed(args.seed + 54321)
    curve: list[tuple[int, list[float]]] = []
    obs = env.reset(gen)
    episodes = torch.zeros(args.runs, dtype=torch.long)
    recent: list[Tensor] = []
    start = time.time()
    t_env = t_learn = t_eval = 0.0

    def evaluate(step: int, n: int) -> list[float]:
        nonlocal t_eval
        t0 = time.time()
        returns = evaluate_greedy(learner, eval_env, n, eval_gen).mean(1).tolist()
        t_eval += time.time() - t0
        train = torch.cat(recent).mean().item() if recent else float("nan")
        speed = step * args.runs / max(time.time() - start - t_eval, 1e-9)
        print(f"step {step:7d}  greedy {np.mean(returns):.3f} per run {[round(x, 3) for x in returns]}  "
              f"train {train:.3f}  eps {learner.explorer.epsilon().mean():.3f}  "
              f"episodes {episodes.float().mean():.0f}  "
              f"{speed:.0f} env steps/s  ({time.time() - start:.0f} s)", flush=True)
        recent.clear()
        return returns

    for t in range(1, args.steps + 1):
        t0 = time.perf_counter()
        action = learner.act(obs, gen)
        res = env.step(action, gen)
        t1 = time.perf_counter()
        learner.observe(Experience(obs, action.action, action.param, res.reward, res.next_obs, res.terminated,
                                   res.truncated))
        learner.update(gen)
        t2 = time.perf_counter()
        t_env, t_learn = t_env + (t1 - t0), t_learn + (t2 - t1)
        ended = res.terminated | res.truncated
        if bool(ended.any()):
            episodes += ended.long()
            recent.append(res.info["episode_return"][ended])
        obs = res.obs
        if t % args.eval_every == 0 and t < args.steps:
            curve.append((t, evaluate(t, args.eval_episodes)))
    train_wall = time.time() - start - t_eval
    final = evaluate_greedy(learner, eval_env, args.final_episodes, eval_gen)
    per_run = final.mean(1).tolist()
    curve.append((args.steps, per_run))
    wall = time.time() - start
    summary = {
        "final_greedy_return_per_run": per_run, "final_mean": float(np.mean(per_run)),
        "final_sd_over_runs": float(np.std(per_run)), "final_episodes": args.final_episodes,
        "steps_per_run": args.steps, "runs": args.runs, "episodes_per_run": episodes.tolist(),
        "env_steps_per_s": args.steps * args.runs / train_wall, "lockstep_steps_per_s": args.steps / train_wall,
        "time_env_act_s": round(t_env, 1), "time_learn_s": round(t_learn, 1), "time_eval_s": round(t_eval, 1),
        "wall_s": round(wall, 1), "curve": curve, "args": {k: (str(v) if isinstance(v, Path) else v)
                                                           for k, v in vars(args).items()},
    }
    print(json.dumps({k: v for k, v in summary.items() if k not in ("curve", "args")}, indent=1))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
