"""A custom ExplorationModule: a count bonus on the softmax and widths that shrink with practice.

    python examples/custom_explorer.py --steps 4000
    python -m torchparam.run hydra.searchpath=[file://examples/conf] explorer=count_bonus steps=2000
    python -m torchparam.run hydra.searchpath=[file://examples/conf] explorer=count_bonus '+sweep.explorer.c=[0,1]'

(docs/EXTENDING.md walks through it.)
"""

import argparse

import torch

from torchparam.checks import Number, register_hparams
from torchparam.explore import Exploration, ExplorationModule
from torchparam.functional import boltzmann_logits


class CountBonus(ExplorationModule):
    """softmax(beta (Q + c / sqrt(1 + n_a))), sigma_a = sigma0 / sqrt(1 + n_a / 100); n_a counts action a, per run."""

    #: per-run hyper-parameters, declared once: checked in the constructor and by run-axis sweeps
    HPARAMS = {"beta": Number(ge=0), "c": Number(ge=0), "sigma0": Number(gt=0)}

    def __init__(self, runs, num_actions, num_params, *, beta=8.0, c=0.5, sigma0=25.0):
        super().__init__()
        register_hparams(self, runs, "explorer", beta=beta, c=c, sigma0=sigma0)  # [R] buffers
        self.register_buffer("counts", torch.zeros(runs, num_actions))  # state in buffers: checkpointed
        self.num_actions, self.num_params = num_actions, num_params
        self.check_hparams()

    def forward(self, obs, q):
        self.check_q(q)
        bonus = self.c[:, None] / torch.sqrt(1.0 + self.counts)
        sigma = self.sigma0[:, None] / torch.sqrt(1.0 + self.counts / 100.0)
        return Exploration(boltzmann_logits(q + bonus, self.beta), sigma.unsqueeze(-1).expand(-1, -1, self.num_params),
                           self.beta)

    def observe(self, transition):
        self.counts[torch.arange(self.counts.shape[0]), transition.action.action] += 1

    def stats(self):
        return {"count_bonus/count_max": self.counts.max(1).values}  # TensorBoard tag count_bonus/count_max


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=4000)
    args = parser.parse_args()
    from torchparam import EngagementTask, ParamActorCritic
    from torchparam.experiment import Experiment

    env, g = EngagementTask(10), torch.Generator().manual_seed(0)
    agent = ParamActorCritic(10, env.obs_dim, env.space, gamma=0.9, alpha_q=0.1, alpha_critic=0.1, alpha_actor=0.1)
    exp = Experiment(env, agent, CountBonus(10, 6, 1), args.steps, g)
    while exp.t < args.steps:
        exp.step()
    print(f"mean engagement {exp.recorder.arrays()['engagement'].mean():.3f} over 10 runs")


if __name__ == "__main__":
    main()
