"""meta_state vs meta vs fixed exploration on the multi-context engagement task (docs/MULTISTATE.md).

Two scenarios of ``env=multi_context`` (3 people; each person's optimal tuple changes every 1000
steps, the three schedules staggered; the authors' reward centred on E = 5):

- ``onehot``: one-hot observations, the person changes every 50 steps in turn;
- ``features``: each person is seen as a fixed random 8-dimensional feature vector, and the person
  changes at random (probability 0.02 per step); ``meta_state`` then learns a context id
  (``state_id=table``). The agent's steps are normalised (``agent.step=normalized``) so that its
  learning rates mean what they mean on one-hot features (|phi|^2 is about 8 here).

Every explorer gets ``--runs`` runs of ``--steps`` steps with the same agent: tabular Q-learning and
actor-critic (linear in the observation), the authors' ``tcds_meta`` constants (learning rates
doubled, as their feature vector doubles every step). meta and meta_state share the meta
constants; fixed uses ``tcds_fixed``'s beta 35 and sigma 19.

    python examples/compare_multi_context.py --figure docs/img/multi_context.png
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

CONF = str(Path(__file__).resolve().parents[1] / "conf")
AGENT = ["agent.gamma=0.95", "agent.alpha_q=0.8", "agent.alpha_critic=0.8", "agent.alpha_actor=0.6"]
META = ["explorer.reading=integrated", "explorer.tau1=10", "explorer.tau2=10", "explorer.mu=0.05", "explorer.b0=2",
        "explorer.g=100"]
EXPLORERS = {
    "meta_state": ["explorer=meta_state", *META],
    "meta": ["explorer=meta", *META],
    "fixed": ["explorer=fixed", "explorer.beta=35", "explorer.sigma=19"],
}
SCENARIOS = {
    "onehot": ["env=multi_context", "env.reward=code", "env.context_mode=cycle", "env.context_period=50"],
    "features": ["env=multi_context", "env.reward=code", "env.observation=features", "env.feature_dim=8",
                 "env.context_mode=random", "env.context_prob=0.02", "agent.step=normalized"],
}
EXTRA = {("features", "meta_state"): ["explorer.state_id=table", "explorer.states=8"]}


def run(scenario: str, explorer: str, runs: int, steps: int, seed: int) -> dict:
    overrides = [*SCENARIOS[scenario], *AGENT, *EXPLORERS[explorer], *EXTRA.get((scenario, explorer), []),
                 f"runs={runs}", f"steps={steps}", f"seed={seed}"]
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    exp = build_experiment(cfg)
    start = time.time()
    while exp.t < steps:
        exp.step()
    a = exp.recorder.arrays()
    per_run = a["engagement"].mean(1)
    contexts = [float(a["engagement"][a["context"] == c].mean()) for c in range(3)]
    out = {"mean": float(per_run.mean()), "sd_over_runs": float(per_run.std()), "per_context": contexts,
           "wall_s": round(time.time() - start, 1), "overrides": overrides, "curve": a["engagement"].mean(0)}
    if explorer == "meta_state":
        out["memories_used"] = float(a["meta_states_used"][:, -1].mean())
    print(f"{scenario:9s} {explorer:10s} mean engagement {out['mean']:.2f} +- {out['sd_over_runs']:.2f} "
          f"(per context {', '.join(f'{c:.2f}' for c in contexts)}; {out['wall_s']} s)", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("outputs/multi_context"))
    parser.add_argument("--figure", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {s: {e: run(s, e, args.runs, args.steps, args.seed) for e in EXPLORERS} for s in SCENARIOS}
    table = {s: {e: {k: v for k, v in r.items() if k != "curve"} for e, r in rs.items()} for s, rs in results.items()}
    (args.out / "multi_context_results.json").write_text(json.dumps(table, indent=2))

    from torchparam import plots  # matplotlib with the Agg backend

    fig, axes = plots.plt.subplots(len(SCENARIOS), 1, figsize=(9, 3.2 * len(SCENARIOS)), sharex=True)
    window = 50
    for ax, (scenario, rs) in zip(np.atleast_1d(axes), results.items()):
        for i, (name, r) in enumerate(rs.items()):
            smooth = np.convolve(r["curve"], np.ones(window) / window, mode="valid")
            ax.plot(np.arange(len(smooth)) + window - 1, smooth, color=f"C{i}", lw=1.2,
                    label=f"{name}: {r['mean']:.2f} +- {r['sd_over_runs']:.2f}")
        ax.set(ylabel="engagement", ylim=(0, 10.2), title=f"{scenario} observations ({args.runs} runs, mean over runs, "
                                                           f"{window}-step average)")
        ax.legend(loc="lower right", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("step")
    fig.tight_layout()
    plots.save(fig, args.figure or args.out / "multi_context.png")


if __name__ == "__main__":
    main()
