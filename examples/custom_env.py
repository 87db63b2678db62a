"""A custom Gymnasium environment with a parameterized action space, trained with torchparam's agent.

    python examples/custom_env.py --steps 3000
    python -m torchparam.run env=gym env.id=examples.custom_env:Dart-v0 env.rescale=true runs=8 steps=3000
"""

import argparse

import gymnasium
import numpy as np
import torch
from gymnasium import spaces


class Dart(gymnasium.Env):
    """Walk along [0, 10] (``step(dx)``, dx in [-2, 2]), then ``throw(strength)`` (in [0, 10]) at the target.

    The throw lands at position + strength and ends the episode with reward 1 - |landing - target| / 10;
    a walk costs 0.01. Observation: (position, target) / 10. Episodes are cut after 20 steps.
    """

    def __init__(self):
        self.action_space = spaces.Tuple((spaces.Discrete(2), spaces.Tuple((
            spaces.Box(-2.0, 2.0, (1,), np.float32), spaces.Box(0.0, 10.0, (1,), np.float32)))))
        self.observation_space = spaces.Box(0.0, 1.0, (2,), np.float32)

    def _obs(self):
        return np.array([self.pos, self.target], np.float32) / 10

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.target = 0.0, float(self.np_random.uniform(5.0, 10.0))
        return self._obs(), {}

    def step(self, action):
        kind, (dx, strength) = action
        if kind == 0:
            self.pos = float(np.clip(self.pos + dx[0], 0.0, 10.0))
            return self._obs(), -0.01, False, False, {}
        return self._obs(), 1.0 - abs(self.pos + float(strength[0]) - self.target) / 10, True, False, {}


gymnasium.register("Dart-v0", entry_point=Dart, max_episode_steps=20)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args()
    from torchparam import ParamActorCritic
    from torchparam.envs.gym_adapter import GymAdapter
    from torchparam.experiment import Experiment
    from torchparam.explore import MetaExplorer

    env = GymAdapter(args.runs, id="Dart-v0", seed=0, rescale=True)
    g = torch.Generator().manual_seed(0)
    agent = ParamActorCritic(args.runs, env.obs_dim, env.space, gamma=0.9, alpha_q=0.1, alpha_critic=0.1,
                             alpha_actor=0.1, hidden=[32], step="normalized", theta_bound="tanh", generator=g)
    explorer = MetaExplorer(args.runs, 2, 1, reading="integrated", mu=1.0, b0=5.0, slope=5.0, g=1.0,
                            sigma_max=1.0, sigma_zero=0.5)
    exp = Experiment(env, agent, explorer, args.steps, g)
    while exp.t < args.steps:
        exp.step()
    returns = exp.recorder.arrays()["episode_return"]
    first, last = (np.nanmean(returns[:, s]) for s in (slice(0, args.steps // 5), slice(-args.steps // 5, None)))
    print(f"mean episode return: first fifth {first:.3f}, last fifth {last:.3f}")


if __name__ == "__main__":
    main()
