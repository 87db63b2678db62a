"""Deep-network options: initialisation, input normalisation, normalised steps, bounded theta(s), the actor's error."""

import pytest
import torch

from torchparam.agent import ParamActorCritic
from torchparam.nets import Actor, RunNet, RunNormalizer
from torchparam.spaces import ParamAction, ParamActionSpace

SPACE = ParamActionSpace.uniform(3, 1, -1.0, 1.0)


def test_orthogonal_and_normal_initialisations_are_independent_per_run():
    g = torch.Generator().manual_seed(0)
    net = RunNet(3, 8, 4, hidden=[16], init="orthogonal", init_scale=2.0, out_init_scale=1.0, generator=g)
    w = net.layers[0].weight  # [R, 8, 16]: orthonormal rows, times the scale
    assert torch.allclose(w @ w.transpose(1, 2), 4.0 * torch.eye(8).expand(3, -1, -1), atol=1e-5)
    assert not torch.allclose(w[0], w[1])
    normal = RunNet(200, 50, 50, init="normal", out_init_scale=1.0, generator=g).layers[0].weight
    assert abs(normal.std().item() - 1 / 50**0.5) < 0.005
    with pytest.raises(ValueError, match="init must be one of"):
        RunNet(1, 2, 2, init="xavier")


def test_normalized_steps_move_the_output_by_the_coefficient():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(4, 5, generator=g)
    linear = RunNet(4, 5, 3, bias=True, out_init_scale=1.0, step="normalized", generator=g)
    coeff = torch.zeros(4, 3)
    coeff[:, 1] = torch.tensor([0.5, -1.0, 2.0, 0.0])
    before = linear(x)
    linear.ascend(x, coeff)
    assert torch.allclose(linear(x) - before, coeff, atol=1e-5)  # exact for a linear net
    mlp = RunNet(4, 5, 3, hidden=[32], out_init_scale=1.0, step="normalized", generator=g)
    before = mlp(x)
    mlp.ascend(x, coeff * 1e-3)
    moved = (mlp(x) - before)[:, 1]  # the stepped output, to first order (the others move through shared layers)
    assert torch.allclose(moved, coeff[:, 1] * 1e-3, rtol=0.02, atol=1e-7)


def test_normalized_steps_equal_plain_steps_on_one_hot_features():
    x = torch.eye(3)[[0, 2]]
    plain = RunNet(2, 3, 2, out_init_scale=1.0, generator=torch.Generator().manual_seed(0))
    normed = RunNet(2, 3, 2, out_init_scale=1.0, step="normalized", generator=torch.Generator().manual_seed(0))
    coeff = torch.tensor([[0.3, 0.0], [0.0, -0.7]])
    plain.ascend(x, coeff), normed.ascend(x, coeff)
    assert torch.allclose(plain.layers[0].weight, normed.layers[0].weight, atol=1e-6)


def test_running_normalizer_standardises_with_per_run_statistics():
    g = torch.Generator().manual_seed(2)
    data = torch.randn(500, 2, 3, generator=g) * torch.tensor([1.0, 10.0, 0.1]) + torch.tensor([5.0, -3.0, 0.0])
    norm = RunNormalizer(2, 3)
    for row in data:
        norm.update(row)
    assert torch.allclose(norm.mean, data.mean(0), atol=1e-4)
    out = torch.stack([norm(row) for row in data])
    assert torch.allclose(out.mean(0), torch.zeros(2, 3), atol=1e-3)
    assert torch.allclose(out.std(0, unbiased=False), torch.ones(2, 3), atol=1e-2)
    state = {k: v.clone() for k, v in norm.state_dict().items()}
    norm(data[0])
    assert all(torch.equal(v, norm.state_dict()[k]) for k, v in state.items())  # forward changes nothing


def test_agent_with_running_normalisation_updates_it_after_each_step():
    agent = ParamActorCritic(2, 3, SPACE, hidden=[8], normalize="running", generator=torch.Generator().manual_seed(0))
    obs = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0]])
    a = ParamAction(torch.tensor([0, 1]), torch.zeros(2, 1))
    agent.update(obs, a, torch.ones(2), obs, torch.zeros(2, dtype=torch.bool))
    assert agent.normalizer.count.flatten().tolist() == [1.0, 1.0] and torch.equal(agent.normalizer.mean, obs)
    assert torch.equal(agent.features(obs), torch.zeros(2, 3))


def test_bounded_theta_stays_within_the_bounds_and_steps_follow_the_chain_rule():
    space = ParamActionSpace(torch.tensor([[0.0], [-10.0]]), torch.tensor([[30.0], [10.0]]))
    actor = Actor(2, 4, 2, 1, hidden=[8], out_init_scale=50.0, bounds=(space.low, space.high),
                  generator=torch.Generator().manual_seed(3))
    x = torch.randn(2, 4, generator=torch.Generator().manual_seed(4)) * 10
    theta = actor(x)
    assert bool((theta[:, 0] >= 0).all() and (theta[:, 0] <= 30).all() and (theta[:, 1].abs() <= 10).all())
    coeff = torch.randn(2, 2, 1, generator=torch.Generator().manual_seed(5))
    before = [p.detach().clone() for p in actor.parameters()]
    for p in actor.parameters():
        p.grad = None
    (actor(x) * coeff).sum().backward()
    expected = [b + p.grad for b, p in zip(before, actor.parameters())]
    actor.ascend(x, coeff)
    assert all(torch.allclose(p, e, atol=1e-5) for p, e in zip(actor.parameters(), expected))


def test_bounded_theta_starts_at_theta_init_in_the_middle():
    agent = ParamActorCritic(2, 1, SPACE, theta_bound="tanh", theta_init=0.0)
    assert torch.equal(agent.actor(torch.ones(2, 1)), torch.zeros(2, 3, 1))


@pytest.mark.parametrize("actor_error", ["td", "q"])
def test_the_actor_step_is_scaled_by_the_chosen_error(actor_error):
    agent = ParamActorCritic(1, 1, SPACE, gamma=0.5, alpha_q=0.5, alpha_critic=0.5, alpha_actor=0.5,
                             actor_error=actor_error)
    with torch.no_grad():
        agent.critic.layers[0].weight[:] = 2.0  # V = 2, Q = 0: delta = 1 + 1 - 2 = 0, q_err = 1
    obs = torch.ones(1, 1)
    agent.update(obs, ParamAction(torch.tensor([1]), torch.tensor([[0.8]])), torch.ones(1), obs, torch.tensor([False]))
    moved = agent.actor(obs)[0, 1, 0].item()
    assert moved == pytest.approx(0.0 if actor_error == "td" else 0.5 * 1.0 * 0.8)


@pytest.mark.parametrize("kwargs, message", [
    ({"normalize": "batch"}, "agent.normalize must be one of"),
    ({"theta_bound": "sigmoid"}, "agent.theta_bound must be one of"),
    ({"actor_error": "advantage"}, "agent.actor_error must be one of"),
    ({"step": "adam"}, "agent.step must be one of"),
    ({"out_init_scale": float("nan")}, "agent.out_init_scale must be a finite number >= 0, got nan"),
    ({"init": "xavier"}, "init must be one of"),
])
def test_bad_options_raise_naming_the_key(kwargs, message):
    with pytest.raises(ValueError) as err:
        ParamActorCritic(1, 1, SPACE, **kwargs)
    assert message in str(err.value)


def test_bounded_theta_step_matches_the_chain_rule_worked_by_hand():
    # bounds [0, 4]: c = h = 2; a linear net at w = 0 with x = 2 gives y = 0, so theta = 2 + 2 tanh(-1)
    # and dtheta/dw = sech^2(-1) x = 0.419974 * 2; a coefficient of 0.5 moves w by 0.419974.
    actor = Actor(1, 1, 1, 1, bounds=(torch.tensor([[0.0]]), torch.tensor([[4.0]])))
    x = torch.full((1, 1), 2.0)
    assert abs(actor(x).item() - (2.0 - 2.0 * 0.7615941559557649)) < 1e-6
    actor.ascend(x, torch.full((1, 1, 1), 0.5))
    assert abs(actor.layers[0].weight.item() - 0.41997434161402614) < 1e-6
