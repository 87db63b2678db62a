"""The experiment loop: act, step, observe, learn, record; then write the run's artifacts."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchparam import plots
from torchparam.agent import ParamActorCritic
from torchparam.config import build, to_container
from torchparam.dashboard import Dashboard
from torchparam.envs.base import TensorEnv
from torchparam.explore.base import ExplorationModule, Transition
from torchparam.recorder import Recorder, save_npz


class Experiment:
    """R runs of one agent, explorer and environment advancing in lockstep.

    Args:
        env: a batched environment.
        agent: the parameterized actor-critic.
        explorer: the exploration controller.
        steps: T, the number of steps to record.
        generator: the one source of randomness of all R runs.
    """

    def __init__(self, env: TensorEnv, agent: ParamActorCritic, explorer: ExplorationModule, steps: int,
                 generator: torch.Generator):
        self.env, self.agent, self.explorer, self.generator = env, agent, explorer, generator
        self.recorder = Recorder(env.runs, steps)
        self.steps = steps
        self.obs = env.reset(generator)
        self.t = 0

    @torch.no_grad()
    def step(self) -> None:
        """Advance every run by one step and record it (entry t describes step t)."""
        env, agent, explorer, obs = self.env, self.agent, self.explorer, self.obs
        if hasattr(env, "optimal"):
            a_star, mu_star = env.optimal(self.t)
            self.recorder.record_shared(self.t, {"optimal_action": a_star, "optimal_param": float(mu_star)})
        decision, theta = agent.act(obs, explorer, self.generator)
        result = env.step(decision.action, self.generator)
        explorer.observe(Transition(obs, decision.action, result.reward, result.next_obs,
                                    result.terminated, result.truncated))
        update = agent.update(obs, decision.action, result.reward, result.next_obs, result.terminated, theta=theta)
        squeeze = (lambda x: x.squeeze(-1)) if env.space.num_params == 1 else (lambda x: x)  # noqa: E731
        self.recorder.record(self.t, {
            **result.info,
            "reward": result.reward,
            "action": decision.action.action,
            "param": squeeze(decision.action.param),
            "beta": decision.beta,
            "sigma": squeeze(decision.sigma),
            "prob": decision.probs,
            "theta": squeeze(theta),
            "td_error": update.td_error,
            "q_error": update.q_error,
            **{tag.replace("/", "_"): value for tag, value in explorer.stats().items()},
        })
        self.obs = result.obs
        self.t += 1


def build_experiment(cfg: DictConfig) -> Experiment:
    """Compose environment, agent and explorer from a config (``cfg.runs`` runs on ``cfg.device``)."""
    device = torch.device(cfg.device)
    generator = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
    env = build(cfg.env, runs=cfg.runs, device=device)
    agent = build(cfg.agent, runs=cfg.runs, obs_dim=env.obs_dim, space=env.space, generator=generator).to(device)
    explorer = build(cfg.explorer, runs=cfg.runs, num_actions=env.space.num_actions,
                     num_params=env.space.num_params).to(device)
    if device.type != "cpu":
        generator = torch.Generator(device=device).manual_seed(int(cfg.seed))
    return Experiment(env, agent, explorer, int(cfg.steps), generator)


def summarize(arrays: dict[str, np.ndarray], cfg: DictConfig, steps_done: int) -> dict[str, Any]:
    """Headline numbers: mean engagement (or reward) per schedule phase and overall, with sd over runs."""
    key = "engagement" if "engagement" in arrays else "reward"
    values = arrays[key]
    out: dict[str, Any] = {"runs": int(values.shape[0]), "steps_done": steps_done, "metric": key}
    if steps_done == 0:
        return out
    per_run = values.mean(axis=1)
    out[f"mean_{key}"] = float(per_run.mean())
    out[f"sd_{key}_over_runs"] = float(per_run.std())
    if "optimal_action" in arrays:
        switches = plots.switch_steps(arrays["optimal_action"], arrays["optimal_param"])
        bounds = [0, *switches, steps_done]
        out["phases"] = [
            {"start": a, "stop": b, "action": f"a{int(arrays['optimal_action'][a]) + 1}",
             "param": float(arrays["optimal_param"][a]),
             f"mean_{key}": float(values[:, a:b].mean()), f"sd_{key}_over_runs": float(values[:, a:b].mean(1).std())}
            for a, b in zip(bounds[:-1], bounds[1:])
        ]
    container = to_container(cfg)
    out["config"] = {k: container[k] for k in ("seed", "runs", "steps", "device")}
    out["config"].update({group: container[group] for group in ("env", "agent", "explorer")})
    return out


def run_experiment(cfg: DictConfig, out_dir: Path) -> dict[str, Any]:
    """Run a configured experiment and write its artifacts into ``out_dir``.

    Whatever happens inside the loop, everything recorded up to the failing step is written
    (``metrics.npz``, ``summary.json``, TensorBoard, the figure) before the error propagates.

    Returns:
        The summary (also written to ``summary.json``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    exp = build_experiment(cfg)
    dashboard = Dashboard(out_dir / "tb", exp.env.space.num_actions)
    dashboard.add_config(OmegaConf.to_yaml(cfg))
    quiet = not cfg.progress or not sys.stderr.isatty()
    summary: dict[str, Any] = {}
    try:
        with tqdm(total=exp.steps, disable=quiet, desc="torchparam", unit="step") as bar:
            while exp.t < exp.steps:
                exp.step()
                bar.update()
                if exp.t % cfg.flush_every == 0:
                    dashboard.write(exp.recorder.arrays(exp.t), exp.t)
    finally:
        summary = write_artifacts(exp, cfg, out_dir, dashboard)
    return summary


def write_artifacts(exp: Experiment, cfg: DictConfig, out_dir: Path, dashboard: Dashboard) -> dict[str, Any]:
    """Save ``metrics.npz``, ``summary.json``, the TensorBoard tail and ``figures/run.png`` of steps done."""
    arrays = exp.recorder.arrays(exp.t)
    save_npz(out_dir / "metrics.npz", arrays)
    summary = summarize(arrays, cfg, exp.t)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    try:
        dashboard.write(arrays, exp.t)
        if cfg.figure and exp.t > 0:
            fig = plots.run_figure(arrays, title=f"{cfg.explorer._target_.rsplit('.', 1)[-1]}, {exp.env.runs} runs")
            dashboard.add_figure("figures/run", fig)
            plots.save(fig, out_dir / "figures" / "run.png")
    finally:
        dashboard.close()
    return summary
