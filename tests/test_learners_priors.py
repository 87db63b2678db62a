"""MP-DQN's hand-crafted starting actors (agent.prior) and the learner's options to make deep runs cheaper."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchparam.allocator import keep_freed_memory
from torchparam.envs.goal import GoalEnv
from torchparam.errors import ConfigError
from torchparam.learners import Experience, PDQNLearner
from torchparam.learners.priors import mpdqn_goal, mpdqn_platform, prior
from torchparam.spaces import ParamActionSpace

pytestmark = pytest.mark.usefixtures("one_thread")

GOAL_SPACE = ParamActionSpace(torch.tensor([[-1.0, -1.0]] * 3), torch.tensor([[1.0, 1.0]] * 3))


def goal_learner(**kw) -> PDQNLearner:
    return PDQNLearner(2, 17, GOAL_SPACE, param_sizes=[2, 1, 1], hidden=(16,), actor_hidden=(16,),
                       generator=torch.Generator().manual_seed(0), **kw)


def test_the_goal_prior_walks_ahead_of_the_ball_and_shoots_away_from_the_keeper():
    env = GoalEnv(scale=True, extra_features=True)
    obs, _ = env.reset(seed=3)
    learner = goal_learner()
    weight, bias = mpdqn_goal(17, 4)
    learner.set_initial_params(bias, weight)
    s = torch.tensor(np.stack([obs, obs]), dtype=torch.float32)
    x = learner.actor(s.unsqueeze(1))[:, 0]
    # by hand, from run_goal_pdqn.py's scale_actions weights: features 10, 11 (ball), 14, 15, 16 (MP-DQN's)
    kick_x = -0.375 + 0.5 * obs[10] + 0.0625 * obs[14]
    kick_y = 0.8333333333333333 * obs[11] + 0.1111111111111111 * obs[15]
    left, right = 0.857346647646219686 * obs[16], -0.857346647646219686 * obs[16]
    # the MLP's output layer starts at N(0, 1e-4^2): the prior is all there is at first
    torch.testing.assert_close(x[0], torch.tensor([kick_x, kick_y, left, right], dtype=torch.float32), atol=1e-3,
                               rtol=0)
    # at the start the ball is at x = 1.6 of 20 and the keeper ahead: the first kick aims at x ~ 3 (20 (1 + p))
    assert 2.0 < 20 * (1 + kick_x) < 4.0
    torch.testing.assert_close(learner.actor_target(s.unsqueeze(1)), learner.actor(s.unsqueeze(1)))


def test_the_platform_prior_is_run_3_hop_10_leap_400():
    weight, bias = mpdqn_platform(9, 3)
    assert weight.abs().sum() == 0
    torch.testing.assert_close((bias + 1) / 2 * torch.tensor([30.0, 720.0, 430.0]), torch.tensor([3.0, 10.0, 400.0]))


def test_a_prior_of_the_wrong_task_or_an_unknown_one_is_refused():
    with pytest.raises(ConfigError, match="agent.prior=mpdqn_goal needs 17 observation values and 4 parameters, "
                                          "got 9 and 3"):
        prior("mpdqn_goal", 9, 3)
    with pytest.raises(ConfigError, match="agent.prior must be null or one of \\['mpdqn_goal', 'mpdqn_platform'\\], "
                                          "got 'goal'"):
        prior("goal", 17, 4)
    with pytest.raises(ConfigError, match="initial passthrough weight must be \\[17, 4\\], got \\[4, 17\\]"):
        goal_learner().set_initial_params(torch.zeros(4), torch.zeros(4, 17))


def test_update_every_n_makes_one_update_in_n_calls():
    learner = goal_learner(batch_size=8, learning_starts=8, update_every=3)
    gen = torch.Generator().manual_seed(0)
    updates = []
    for _ in range(20):
        no = torch.zeros(2, dtype=torch.bool)
        learner.observe(Experience(torch.rand(2, 17), torch.randint(0, 3, (2,)), torch.rand(2, 2), torch.rand(2),
                                   torch.rand(2, 17), no, no))
        learner.update(gen)
        updates.append(learner.updates)
    # ready from the 8th call on; updates on its 1st, 4th, 7th, ... call after that
    assert updates[:7] == [0] * 7 and updates[7:] == [1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4, 5]
    assert learner.get_extra_state()["calls"] == 13
    with pytest.raises(ConfigError, match="update_every must be .*, got 0"):
        goal_learner(update_every=0)


def test_freed_memory_is_kept_on_linux():
    assert keep_freed_memory() is True
