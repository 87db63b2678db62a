"""Parameterized epsilon-greedy: the annealing schedule, the true mixture probabilities, the run axis.

Its config schema against the constructor and the YAML file: tests/test_config_schemas.py.
"""

import math

import pytest
import torch

from torchparam.explore import EpsilonExplorer
from torchparam.spaces import ParamActionSpace

SPACE = ParamActionSpace.uniform(4, 1, -100, 100)


def act(ex, q, theta=None, gen=None):
    runs = q.shape[0]
    theta = torch.full((runs, q.shape[1], 1), 30.0) if theta is None else theta
    return ex.act(torch.ones(runs, 1), q, theta, SPACE, gen or torch.Generator().manual_seed(0))


def test_epsilon_anneals_linearly_over_anneal_steps_decisions():
    ex = EpsilonExplorer(1, 4, 1, eps_start=1.0, eps_end=0.1, anneal_steps=100)
    gen, seen = torch.Generator().manual_seed(0), []
    for t in range(150):
        assert ex.epsilon_now().item() == pytest.approx(1.0 - 0.9 * min(t / 100, 1.0), abs=1e-6)
        act(ex, torch.zeros(1, 4), gen=gen)
        seen.append(ex.stats()["explore/epsilon"].item())
    assert seen[0] == 1.0 and seen[50] == pytest.approx(0.55) and seen[100] == pytest.approx(0.1)
    assert seen[-1] == pytest.approx(0.1) and int(ex.steps) == 150
    assert EpsilonExplorer(1, 4, 1, anneal_steps=0).epsilon_now().item() == pytest.approx(0.1)


@pytest.mark.parametrize("mode", ["greedy", "softmax"])
def test_epsilon_recorded_probabilities_are_the_true_mixture(mode):
    """20000 runs draw once each (fixed generator); frequencies within 5 binomial sd (<= 0.0175) of probs."""
    n, eps = 20000, 0.3
    ex = EpsilonExplorer(n, 4, 1, eps_start=eps, eps_end=eps, anneal_steps=0, mode=mode, beta=2.0)
    q = torch.tensor([0.0, 0.5, 1.0, 0.2]).expand(n, 4)
    decision = act(ex, q, gen=torch.Generator().manual_seed(11))
    pi = torch.tensor([0.0, 0.0, 1.0, 0.0]) if mode == "greedy" else torch.softmax(2.0 * q[0], 0)
    want = eps / 4 + (1 - eps) * pi
    assert torch.allclose(decision.probs, want.expand(n, 4))
    freq = torch.bincount(decision.action.action, minlength=4).float() / n
    tol = 5 * torch.sqrt(want * (1 - want) / n)
    assert ((freq - want).abs() <= tol).all(), (freq, want)
    assert torch.allclose(ex(torch.ones(n, 1), q).logits.softmax(-1), decision.probs)  # forward agrees
    # parameters: theta (30) exactly when exploiting, uniform on [-100, 100] when exploring
    param = decision.action.param[:, 0]
    explored = param != 30.0
    assert abs(explored.float().mean().item() - eps) < 5 * math.sqrt(eps * (1 - eps) / n)
    u = param[explored]
    assert abs(u.mean().item()) < 5 * 57.7 / math.sqrt(u.numel()) and u.min() >= -100 and u.max() <= 100
    assert u.std().item() == pytest.approx(200 / math.sqrt(12), rel=0.03)
    width = decision.sigma[:, 0]
    assert torch.equal(width[explored], torch.full_like(width[explored], 200 / math.sqrt(12)))
    assert (width[~explored] == 0).all()
    assert torch.isinf(decision.beta).all() if mode == "greedy" else (decision.beta == 2.0).all()


def test_epsilon_exploiting_parameters_can_be_gaussian():
    n = 20000
    ex = EpsilonExplorer(n, 4, 1, eps_start=0.0, eps_end=0.0, anneal_steps=0, sigma=5.0)
    decision = act(ex, torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(n, 4), gen=torch.Generator().manual_seed(5))
    assert (decision.action.action == 0).all()
    x = decision.action.param[:, 0]
    assert abs(x.mean().item() - 30.0) < 5 * 5.0 / math.sqrt(n) and x.std().item() == pytest.approx(5.0, rel=0.03)
    assert (decision.sigma == 5.0).all()


def test_epsilon_uniform_parameters_stay_on_a_grid():
    grid = ParamActionSpace.uniform(4, 1, -100, 100, grid_points=41)
    ex = EpsilonExplorer(500, 4, 1, eps_start=1.0, eps_end=1.0, anneal_steps=0)
    d = ex.act(torch.ones(500, 1), torch.zeros(500, 4), torch.zeros(500, 4, 1), grid, torch.Generator().manual_seed(0))
    assert torch.isin(d.action.param, grid.grid).all()


def test_epsilon_batched_runs_equal_a_loop_of_single_runs():
    settings = [dict(eps_start=1.0, eps_end=0.1, anneal_steps=10), dict(eps_start=0.5, eps_end=0.0, anneal_steps=4)]
    singles = [EpsilonExplorer(1, 4, 1, mode="softmax", beta=3.0, **s) for s in settings]
    batched = EpsilonExplorer(2, 4, 1, mode="softmax", beta=3.0)
    for key in ("eps_start", "eps_end", "anneal_steps"):
        getattr(batched, key).copy_(torch.cat([getattr(s, key) for s in singles]))
    q = torch.randn(2, 4, generator=torch.Generator().manual_seed(1))
    for _ in range(12):
        b = act(batched, q)
        for i, s in enumerate(singles):
            one = act(s, q[i:i + 1])
            assert torch.allclose(b.probs[i:i + 1], one.probs) and torch.equal(batched.epsilon[i:i + 1], s.epsilon)


def test_epsilon_state_lives_in_buffers_and_moves_with_to():
    ex = EpsilonExplorer(2, 4, 1, anneal_steps=10)
    act(ex, torch.zeros(2, 4))
    assert {"eps_start", "eps_end", "anneal_steps", "beta", "sigma", "steps", "epsilon"} <= set(ex.state_dict())
    copy = EpsilonExplorer(2, 4, 1, anneal_steps=10)
    copy.load_state_dict(ex.state_dict())
    assert int(copy.steps) == 1 and torch.equal(copy.epsilon_now(), ex.epsilon_now())
    ex64 = ex.to(torch.float64)
    assert ex64.epsilon.dtype == torch.float64 and ex64.steps.dtype == torch.long
    exp = ex64(torch.ones(2, 1, dtype=torch.float64), torch.zeros(2, 4, dtype=torch.float64))
    assert exp.logits.dtype == torch.float64


@pytest.mark.parametrize("key,value,match", [
    ("eps_start", 1.5, r"explorer.eps_start must be a finite number in \[0, 1\], got 1.5"),
    ("eps_end", -0.1, "explorer.eps_end"),
    ("anneal_steps", -1, "explorer.anneal_steps"), ("mode", "boltzmann", "explorer.mode"),
    ("beta", float("nan"), "explorer.beta"), ("sigma", -1.0, "explorer.sigma"),
])
def test_epsilon_bad_values_name_the_key(key, value, match):
    with pytest.raises(ValueError, match=match):
        EpsilonExplorer(1, 4, 1, **{key: value})
