"""The Kalman explorer: bonus ordering, width formula, the filter it drives, states, run axis, config."""

import dataclasses
import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchparam.config import KalmanExplorerConfig, build, register_configs
from torchparam.errors import ConfigError
from torchparam.explore import KalmanExplorer
from torchparam.explore.base import Transition
from torchparam.filters.ktd import KalmanTD
from torchparam.spaces import ParamAction, ParamActionSpace

CONF = str(Path(__file__).resolve().parents[1] / "conf")
SPACE = ParamActionSpace.uniform(3, 1, -100, 100)


def transition(action, reward, obs=None, next_obs=None, terminated=None):
    action = torch.as_tensor(action)
    runs = action.shape[0]
    obs = torch.ones(runs, 1) if obs is None else obs
    next_obs = obs if next_obs is None else next_obs
    no = torch.zeros(runs, dtype=torch.bool)
    return Transition(obs, ParamAction(action, torch.zeros(runs, 1)), torch.as_tensor(reward, dtype=torch.float32),
                      next_obs, no if terminated is None else terminated, no)


def test_kalman_larger_variance_gets_larger_probability():
    ex = KalmanExplorer(2, 3, 1, gamma=0.9, beta=2.0, phi=7.0)
    ex.filter.mean.fill_(0.5)  # all else equal
    ex.filter.cov.copy_(torch.diag_embed(torch.tensor([[0.1, 0.3, 0.2], [1.0, 0.5, 0.9]])))
    probs = ex(torch.ones(2, 1), torch.zeros(2, 3)).logits.softmax(-1)
    assert probs[0].argsort().tolist() == [0, 2, 1] and probs[1].argsort().tolist() == [1, 2, 0]
    want = torch.softmax(2.0 * (0.5 + 7.0 * torch.tensor([0.1, 0.3, 0.2])), 0)
    assert torch.allclose(probs[0], want)
    ex.phi.zero_()  # without the bonus, equal means give equal probabilities
    assert torch.allclose(ex(torch.ones(2, 1), torch.zeros(2, 3)).logits.softmax(-1), torch.full((2, 3), 1 / 3))


def test_kalman_ignores_the_agents_q_values():
    ex = KalmanExplorer(1, 3, 1, gamma=0.9)
    a = ex(torch.ones(1, 1), torch.tensor([[0.0, 100.0, -5.0]]))
    b = ex(torch.ones(1, 1), torch.zeros(1, 3))
    assert torch.equal(a.logits, b.logits)


def test_kalman_widths_follow_the_increasing_sigmoid():
    ex = KalmanExplorer(1, 4, 2, gamma=0.9, nu=650.0)
    var = torch.tensor([0.0, 0.001, 0.005, 1.0])
    ex.filter.cov.copy_(torch.diag(var)[None])
    sigma = ex(torch.ones(1, 1), torch.zeros(1, 4)).sigma
    want = [20.0 / (1.0 + 19.0 * math.exp(-650.0 * v)) for v in var.tolist()]  # the authors' code
    assert sigma.shape == (1, 4, 2)
    assert sigma[0, :, 0].tolist() == pytest.approx(want, rel=1e-5) and torch.equal(sigma[..., 0], sigma[..., 1])
    assert want[0] == pytest.approx(1.0) and want[-1] == pytest.approx(20.0)
    ex.sigma_zero.fill_(0.01)  # G(0) below the floor: floored at 0.1
    assert ex(torch.ones(1, 1), torch.zeros(1, 4)).sigma[0, 0, 0].item() == pytest.approx(0.1)
    stats = ex.stats()
    assert stats["ktd/cov_diag"].shape == stats["ktd/q"].shape == stats["ktd/sigma"].shape == (1, 4)


def test_kalman_observe_predicts_once_and_corrects_like_the_filter():
    gen = torch.Generator().manual_seed(0)
    ex = KalmanExplorer(3, 3, 1, gamma=0.8, beta=1.0, eta=0.01)
    ref = KalmanTD(3, 3, gamma=0.8, eta=0.01)
    obs, theta = torch.ones(3, 1), torch.zeros(3, 3, 1)
    for _ in range(30):
        decision = ex.act(obs, torch.zeros(3, 3), theta, SPACE, gen)
        ex.act(obs, torch.zeros(3, 3), theta, SPACE, gen)  # a second decision before observe: no second predict
        reward = torch.rand(3, generator=gen)
        ex.observe(transition(decision.action.action, reward))
        ref.predict()
        ref.update(decision.action.action, reward, next_index=torch.arange(3).expand(3, 3))
        assert torch.equal(ex.filter.mean, ref.mean) and torch.equal(ex.filter.cov, ref.cov)
    for _ in range(3):  # without act, observe predicts first
        ex.observe(transition([0, 1, 2], torch.ones(3)))
        ref.predict()
        ref.update(torch.tensor([0, 1, 2]), torch.ones(3), next_index=torch.arange(3).expand(3, 3))
    assert torch.equal(ex.filter.cov, ref.cov)
    before = ex.filter.cov.clone()
    ex(obs, torch.zeros(3, 3))
    assert torch.equal(ex.filter.cov, before)  # forward changes nothing


def test_kalman_tabular_states_index_state_action_pairs():
    ex = KalmanExplorer(2, 2, 1, gamma=0.9, states=3)
    ref = KalmanTD(2, 6, gamma=0.9)
    eye = torch.eye(3)
    steps = [([0, 2], [1, 0], [1, 2], [False, False]), ([1, 2], [0, 1], [2, 0], [False, True]),
             ([2, 0], [1, 1], [0, 0], [True, False])]
    for s, a, s2, term in steps:
        obs, nxt, term = eye[s], eye[s2], torch.tensor(term)
        ex.observe(transition(a, [1.0, -0.5], obs, nxt, term))
        ref.predict()
        ref.update(torch.tensor(s) * 2 + torch.tensor(a), torch.tensor([1.0, -0.5]),
                   next_index=torch.tensor(s2)[:, None] * 2 + torch.arange(2), terminated=term)
    assert torch.equal(ex.filter.mean, ref.mean) and torch.equal(ex.filter.cov, ref.cov)
    mean, var = ex.values(torch.tensor([1, 2]))
    assert torch.equal(mean, torch.stack([ref.mean[0, 2:4], ref.mean[1, 4:6]]))  # states 1 and 2: entries s K + a
    assert torch.equal(var, torch.stack([ref.cov[0].diagonal()[2:4], ref.cov[1].diagonal()[4:6]]))
    assert torch.equal(ex.stats()["ktd/q"], torch.stack([ref.mean[0, 0:2], ref.mean[1, 0:2]]))  # last states: 0, 0
    with pytest.raises(ConfigError, match="explorer.states=3 needs one-hot"):
        ex(torch.tensor([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]]), torch.zeros(2, 2))
    with pytest.raises(ConfigError, match="explorer.states=3"):
        ex(torch.ones(2, 1), torch.zeros(2, 2))


def test_kalman_single_state_refuses_changing_observations():
    ex = KalmanExplorer(1, 2, 1, gamma=0.9)
    with pytest.raises(ConfigError, match="explorer.states=1 needs a constant observation"):
        ex.observe(transition([0], [1.0], torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]])))


def test_kalman_batched_runs_equal_a_loop_of_single_runs():
    settings = [dict(beta=1.0, phi=7.0, nu=650.0), dict(beta=10.0, phi=0.0, nu=100.0),
                dict(beta=4.0, phi=10.0, nu=2000.0, sigma_zero=5.0)]
    singles = [KalmanExplorer(1, 3, 1, gamma=0.9, **s) for s in settings]
    batched = KalmanExplorer(3, 3, 1, gamma=0.9)
    for key in ("beta", "phi", "nu", "sigma_max", "sigma_zero"):
        getattr(batched, key).copy_(torch.cat([getattr(s, key) for s in singles]))
    gen = torch.Generator().manual_seed(2)
    for _ in range(25):
        actions, rewards = torch.randint(3, (3,), generator=gen), torch.rand(3, generator=gen) * 3
        batched.observe(transition(actions, rewards))
        for i, s in enumerate(singles):
            s.observe(transition(actions[i:i + 1], rewards[i:i + 1]))
    q = torch.randn(3, 3)
    exp = batched(torch.ones(3, 1), q)
    for i, s in enumerate(singles):
        one = s(torch.ones(1, 1), q[i:i + 1])
        assert torch.allclose(batched.filter.cov[i], s.filter.cov[0], atol=1e-6)
        assert torch.allclose(exp.logits[i:i + 1], one.logits, rtol=1e-5, atol=1e-5)
        assert torch.allclose(exp.sigma[i:i + 1], one.sigma, rtol=1e-5)


def test_kalman_state_lives_in_buffers_and_moves_with_to():
    ex = KalmanExplorer(2, 3, 1, gamma=0.9)
    ex.observe(transition([0, 1], [1.0, 2.0]))
    names = set(ex.state_dict())
    assert {"beta", "phi", "nu", "sigma_max", "sigma_zero", "state", "predicted", "filter.mean", "filter.cov",
            "filter.steps"} <= names
    copy = KalmanExplorer(2, 3, 1, gamma=0.9)
    copy.load_state_dict(ex.state_dict())
    assert torch.equal(copy.filter.cov, ex.filter.cov)
    ex64 = ex.to(torch.float64)
    assert ex64.filter.cov.dtype == torch.float64 and ex64.beta.dtype == torch.float64
    ex64.observe(Transition(torch.ones(2, 1, dtype=torch.float64),
                            ParamAction(torch.tensor([2, 0]), torch.zeros(2, 1, dtype=torch.float64)),
                            torch.tensor([0.5, 0.5], dtype=torch.float64), torch.ones(2, 1, dtype=torch.float64),
                            torch.zeros(2, dtype=torch.bool), torch.zeros(2, dtype=torch.bool)))
    exp = ex64(torch.ones(2, 1, dtype=torch.float64), torch.zeros(2, 3, dtype=torch.float64))
    assert exp.logits.dtype == torch.float64 and exp.sigma.dtype == torch.float64


@pytest.mark.parametrize("key,value,match", [
    ("beta", -1.0, "explorer.beta must be a finite number >= 0"), ("nu", float("nan"), "explorer.nu"),
    ("phi", -2.0, "explorer.phi"),
    ("sigma_zero", 30.0, "explorer.sigma_zero"), ("states", 0, "explorer.states"), ("gamma", 1.5, "explorer.gamma"),
    ("eta", -1.0, "explorer.eta"), ("weights", "fancy", "explorer.weights"), ("clamp", float("nan"), "explorer.clamp"),
])
def test_kalman_bad_values_name_the_key(key, value, match):
    kw = {"gamma": 0.9, key: value}
    with pytest.raises(ValueError, match=match):
        KalmanExplorer(1, 3, 1, **kw)


def test_kalman_config_gamma_follows_the_agent():
    """The schema against the constructor and the YAML file: tests/test_config_schemas.py."""
    assert next(f.default for f in dataclasses.fields(KalmanExplorerConfig) if f.name == "gamma") == "${agent.gamma}"
    register_configs()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=["explorer=kalman"])
        other = compose("config", overrides=["explorer=kalman", "agent.gamma=0.85"])
    assert cfg.explorer.gamma == cfg.agent.gamma and other.explorer.gamma == 0.85
    ex = build(other.explorer, runs=2, num_actions=6, num_params=1)
    assert isinstance(ex, KalmanExplorer) and ex.filter.gamma == 0.85
