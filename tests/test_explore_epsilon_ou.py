"""MP-DQN's epsilon-greedy + Ornstein-Uhlenbeck explorer behind the ExplorationModule interface."""

import math

import pytest
import torch

from torchparam.explore.base import Transition
from torchparam.explore.epsilon_ou import EpsilonOUExplorer
from torchparam.spaces import ParamAction, ParamActionSpace

SPACE = ParamActionSpace.uniform(3, 1, -1.0, 1.0)


def ended(ex, done):
    obs = torch.ones(len(done), 1)
    a = ParamAction(torch.zeros(len(done), dtype=torch.long), torch.zeros(len(done), 1))
    done = torch.tensor(done)
    ex.observe(Transition(obs, a, torch.zeros(len(done)), obs, done, torch.zeros_like(done)))


def test_epsilon_falls_linearly_per_episode_and_per_run():
    ex = EpsilonOUExplorer(2, 3, 1, epsilon_initial=1.0, epsilon_final=0.1, epsilon_episodes=10)
    assert ex.epsilon_now().tolist() == [1.0, 1.0]
    for _ in range(5):
        ended(ex, [True, False])
    assert ex.epsilon_now().tolist() == pytest.approx([0.55, 1.0])  # 1 + (0.1 - 1) * 5 / 10
    for _ in range(20):
        ended(ex, [True, True])
    assert ex.epsilon_now().tolist() == pytest.approx([0.1, 0.1])


def test_greedy_without_epsilon_and_uniform_with_epsilon_one():
    q = torch.tensor([[0.0, 2.0, 1.0]]).repeat(3000, 1)
    theta = torch.full((3000, 3, 1), 0.25)
    g = torch.Generator().manual_seed(0)
    greedy = EpsilonOUExplorer(3000, 3, 1, epsilon_initial=0.0, epsilon_final=0.0, ou_sigma=0.0)
    d = greedy.act(torch.ones(3000, 1), q, theta, SPACE, g)
    assert (d.action.action == 1).all() and torch.equal(d.action.param, theta[:, 1])
    uniform = EpsilonOUExplorer(3000, 3, 1, epsilon_initial=1.0, epsilon_final=1.0)
    counts = torch.bincount(uniform.act(torch.ones(3000, 1), q, theta, SPACE, g).action.action, minlength=3)
    assert ((counts / 3000 - 1 / 3).abs() < 0.03).all()  # 3000 draws: sd of a frequency ~0.009
    assert d.probs[0].tolist() == [0.0, 1.0, 0.0]


def test_ou_noise_reaches_its_stationary_spread_and_random_params_are_uniform():
    theta_ou, sigma = 0.15, 0.1
    ex = EpsilonOUExplorer(4000, 3, 1, epsilon_initial=0.0, epsilon_final=0.0, ou_theta=theta_ou, ou_sigma=sigma)
    g, q, centre = torch.Generator().manual_seed(1), torch.zeros(4000, 3), torch.zeros(4000, 3, 1)
    for _ in range(100):
        d = ex.act(torch.ones(4000, 1), q, centre, SPACE, g)
    want = sigma / math.sqrt(1 - (1 - theta_ou) ** 2)  # N(0, sigma^2 / (1 - (1 - theta)^2))
    assert d.action.param.std().item() == pytest.approx(want, rel=0.05)
    # the noise of the executed action's own process: greedy actions 0, 1, 2 in turn across the runs
    spread = EpsilonOUExplorer(4000, 3, 1, epsilon_initial=0.0, epsilon_final=0.0, ou_sigma=sigma)
    greedy = torch.eye(3)[torch.arange(4000) % 3]
    for _ in range(3):
        d = spread.act(torch.ones(4000, 1), greedy, centre, SPACE, g)
    a = d.action.action
    assert torch.equal(a, torch.arange(4000) % 3)
    assert torch.equal(d.action.param, spread.ou_state[torch.arange(4000), a].clamp(-1, 1))
    assert not torch.equal(spread.ou_state[:, 0], spread.ou_state[:, 1])  # the processes differ per action
    # random parameters on the random choices only: the greedy ones keep theta (0 here, without noise)
    rnd = EpsilonOUExplorer(4000, 3, 1, epsilon_initial=0.5, epsilon_final=0.5, ou_sigma=0.0, random_params=True)
    gen, mine = torch.Generator().manual_seed(2), torch.Generator().manual_seed(2)
    p = rnd.act(torch.ones(4000, 1), q, centre, SPACE, gen).action.param[:, 0]
    explore = torch.rand(4000, generator=mine) < 0.5  # the first draw of the act: explore or not
    assert bool((p[~explore] == 0).all()) and 1800 < int(explore.sum()) < 2200
    assert p.min() >= -1 and p.max() <= 1 and p[explore].std().item() == pytest.approx(2 / math.sqrt(12), rel=0.06)


def test_its_state_is_in_buffers_and_bad_settings_are_refused():
    ex = EpsilonOUExplorer(2, 3, 1)
    assert {"episodes", "ou_state", "epsilon_initial"} <= set(ex.state_dict())
    for kwargs, key in (({"epsilon_final": 2.0}, "explorer.epsilon_final"), ({"ou_theta": 0.0}, "explorer.ou_theta"),
                        ({"epsilon_episodes": -1}, "explorer.epsilon_episodes"),
                        ({"random_params": "yes"}, "explorer.random_params")):
        with pytest.raises(ValueError, match=key):
            EpsilonOUExplorer(2, 3, 1, **kwargs)


def test_epsilon_can_fall_per_step_instead():
    """Goal's one-step episodes would end a per-episode schedule after its first thousand steps."""
    ex = EpsilonOUExplorer(2, 3, 1, epsilon_initial=1.0, epsilon_final=0.2, epsilon_episodes=2, epsilon_steps=8)
    for _ in range(4):
        ended(ex, [True, False])  # episodes end in run 0 only: the step schedule does not care
    assert ex.epsilon_now().tolist() == pytest.approx([0.6, 0.6])  # 1 + (0.2 - 1) * 4 / 8
    for _ in range(10):
        ended(ex, [False, False])
    assert ex.epsilon_now().tolist() == pytest.approx([0.2, 0.2])
    assert "steps" in dict(ex.named_buffers())  # checkpointed with the rest


def test_a_checkpoint_from_before_the_step_counter_still_loads():
    old = EpsilonOUExplorer(2, 3, 1)
    ended(old, [True, False])
    state = {k: v for k, v in old.state_dict().items() if k != "steps"}  # as saved before `steps` existed
    new = EpsilonOUExplorer(2, 3, 1)
    new.load_state_dict(state)
    assert new.episodes.tolist() == [1, 0] and new.steps.tolist() == [0, 0]
    assert torch.equal(new.epsilon_now(), old.epsilon_now())
    del state["episodes"]  # anything else missing is still refused
    with pytest.raises(RuntimeError, match="episodes"):
        EpsilonOUExplorer(2, 3, 1).load_state_dict(state)
