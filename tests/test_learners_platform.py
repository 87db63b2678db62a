"""Multi-pass P-DQN learns Platform from scratch (a slow learning test: minutes on a CPU)."""

from __future__ import annotations

import pytest
import torch

import torchparam  # noqa: F401  (registers torchparam/Platform-v0)
from torchparam.envs.gym_adapter import GymAdapter
from torchparam.learners import Experience, PDQNLearner, evaluate_greedy


@pytest.mark.slow
def test_pdqn_learns_platform_from_scratch():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        runs, steps = 2, 8000
        env = GymAdapter(runs, seed=0, rescale=True)
        eval_env = GymAdapter(runs, seed=500, rescale=True)
        box = env.obs_layout.space
        learner = PDQNLearner(runs, env.obs_dim, env.space, param_sizes=env.layout.sizes,
                              obs_low=torch.as_tensor(box.low), obs_high=torch.as_tensor(box.high),
                              generator=torch.Generator().manual_seed(0))
        gen = torch.Generator().manual_seed(1)
        obs = env.reset(gen)
        for _ in range(steps):
            act = learner.act(obs, gen)
            res = env.step(act, gen)
            learner.observe(Experience(obs, act.action, act.param, res.reward, res.next_obs, res.terminated,
                                       res.truncated))
            learner.update(gen)
            obs = res.obs
        returns = evaluate_greedy(learner, eval_env, 200, torch.Generator().manual_seed(2))
        # MP-DQN reports 0.987 after 20,000 episodes; docs/DEEP.md has this learner's numbers
        assert returns.mean().item() >= 0.9, returns.mean(1).tolist()
    finally:
        torch.set_num_threads(threads)
