"""MP-DQN's exploration: Ornstein-Uhlenbeck statistics and the per-run epsilon schedule."""

from __future__ import annotations

import pytest
import torch

from torchparam.errors import ConfigError
from torchparam.learners.exploration import EpsilonOU, OrnsteinUhlenbeck

pytestmark = pytest.mark.usefixtures("one_thread")


def test_ou_stationary_variance_and_autocorrelation():
    theta, sigma = 0.15, 0.3
    ou = OrnsteinUhlenbeck(4000, 1, theta=theta, sigma=sigma)
    gen = torch.Generator().manual_seed(0)
    for _ in range(100):  # burn-in: (1 - theta)^100 ~ 1e-7 of the start is left
        ou.sample(gen)
    xs = torch.stack([ou.sample(gen)[:, 0] for _ in range(40)])  # [40, 4000]
    var = sigma**2 / (1 - (1 - theta) ** 2)  # 0.325
    # 160,000 draws (correlated in time, independent across runs): the sd of the variance estimate is about 1%
    assert xs.var().item() == pytest.approx(var, rel=0.05)
    assert xs.mean().item() == pytest.approx(0.0, abs=0.03)
    lag1 = ((xs[1:] * xs[:-1]).mean() / xs.var()).item()
    assert lag1 == pytest.approx(1 - theta, abs=0.02)


def test_ou_reset_per_run():
    ou = OrnsteinUhlenbeck(3, 2, sigma=1.0)
    ou.sample(torch.Generator().manual_seed(0))
    ou.reset(torch.tensor([True, False, False]))
    assert ou.state[0].abs().sum() == 0 and ou.state[1].abs().sum() > 0


def test_epsilon_anneals_linearly_per_run_episodes():
    ex = EpsilonOU(2, 3, 3, -torch.ones(3), torch.ones(3), epsilon_initial=1.0, epsilon_final=0.1, epsilon_episodes=10)
    for _ in range(5):
        ex.end_episodes(torch.tensor([True, False]))
    assert ex.epsilon().tolist() == [pytest.approx(0.55), 1.0]
    for _ in range(20):
        ex.end_episodes(torch.tensor([True, True]))
    assert ex.epsilon().tolist() == [pytest.approx(0.1), pytest.approx(0.1)]


def test_greedy_choice_adds_noise_only_to_the_chosen_action():
    owner = torch.eye(3)
    ex = EpsilonOU(2, 3, 3, -torch.ones(3), torch.ones(3), epsilon_initial=0.0, epsilon_final=0.0, ou_sigma=0.5)
    q = torch.tensor([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]])
    params = torch.zeros(2, 3)
    action, out = ex(q, params, owner, torch.Generator().manual_seed(0))
    assert action.tolist() == [1, 0]
    assert out[0, 1] != 0 and out[0, 0] == 0 and out[0, 2] == 0
    assert out[1, 0] != 0 and out[1, 1] == 0


def test_random_choices_are_uniform_with_random_params():
    owner = torch.eye(3)
    ex = EpsilonOU(5000, 3, 3, -torch.ones(3), torch.ones(3), ou_sigma=0.0, random_params=True)  # epsilon 1
    action, out = ex(torch.zeros(5000, 3), torch.zeros(5000, 3), owner, torch.Generator().manual_seed(1))
    freq = torch.bincount(action, minlength=3).float() / 5000
    assert (freq - 1 / 3).abs().max() < 0.03  # sd 0.007
    assert out.min() >= -1 and out.max() <= 1 and out.std() == pytest.approx((1 / 3) ** 0.5, rel=0.05)


def test_bad_values_name_the_key():
    with pytest.raises(ConfigError, match="epsilon_final must be .*, got 1.5"):
        EpsilonOU(1, 2, 2, -torch.ones(2), torch.ones(2), epsilon_final=1.5)
    with pytest.raises(ConfigError, match="ou_theta must be .*, got 0.0"):
        OrnsteinUhlenbeck(1, 1, theta=0.0)
