import pytest
import torch

from torchparam.agent import ParamActorCritic
from torchparam.explore import FixedExplorer
from torchparam.spaces import ParamAction, ParamActionSpace

SPACE = ParamActionSpace.uniform(3, 1, -100, 100)


def make_agent(runs=1, obs_dim=1, **kw):
    args = dict(gamma=0.9, alpha_q=0.3, alpha_critic=0.2, alpha_actor=0.1)
    args.update(kw)
    agent = ParamActorCritic(runs, obs_dim, SPACE, **args)
    return agent


def set_tabular(agent, q, v, theta, scale=1.0):
    """Weights for the constant feature of length obs_dim (scale = 1 / |phi|^2 puts outputs at the values)."""
    with torch.no_grad():
        agent.qhead.layers[0].weight[:] = torch.tensor(q) * scale
        agent.critic.layers[0].weight[:] = torch.tensor([v]) * scale
        agent.actor.layers[0].weight[:] = torch.tensor(theta) * scale


@pytest.mark.parametrize("grad", ["auto", "autograd"])
def test_linear_single_state_update_equals_closed_form(grad):
    agent = make_agent(grad=grad)
    q, v, theta = [0.5, 2.0, -1.0], 1.5, [10.0, -20.0, 30.0]
    set_tabular(agent, q, v, theta)
    obs = torch.ones(1, 1)
    a, x, r = 0, 14.0, 0.7
    agent.update(obs, ParamAction(torch.tensor([a]), torch.tensor([[x]])), torch.tensor([r]), obs,
                 torch.tensor([False]))
    q_err = r + 0.9 * max(q) - q[a]
    delta = r + 0.9 * v - v
    q_new = list(q)
    q_new[a] += 0.3 * q_err
    th_new = list(theta)
    th_new[a] += 0.1 * delta * (x - theta[a])
    assert agent.qhead(obs)[0].tolist() == pytest.approx(q_new, abs=1e-6)
    assert agent.critic(obs).item() == pytest.approx(v + 0.2 * delta, abs=1e-6)
    assert agent.actor(obs)[0, :, 0].tolist() == pytest.approx(th_new, abs=1e-5)


def test_authors_feature_vector_doubles_every_effective_step():
    phi = torch.tensor([[0.0, 1.0, 1.0, 0.0, 0.0]])
    agent = make_agent(obs_dim=5)
    with torch.no_grad():
        agent.critic.layers[0].weight.zero_()
    agent.update(phi, ParamAction(torch.tensor([1]), torch.tensor([[8.0]])), torch.tensor([1.0]), phi,
                 torch.tensor([False]))
    # q_err = delta = 1 from zeros; each output moves by 2 * alpha * error
    assert agent.qhead(phi)[0, 1].item() == pytest.approx(2 * 0.3)
    assert agent.critic(phi).item() == pytest.approx(2 * 0.2)
    assert agent.actor(phi)[0, 1, 0].item() == pytest.approx(2 * 0.1 * 1.0 * 8.0)


def test_cacla_rule_moves_actor_only_after_positive_td_error():
    agent = make_agent(actor_rule="cacla")
    set_tabular(agent, [0, 0, 0], 5.0, [0.0, 0.0, 0.0])
    obs = torch.ones(1, 1)
    # delta = 0 + 0.9 * 5 - 5 < 0: no move
    agent.update(obs, ParamAction(torch.tensor([2]), torch.tensor([[50.0]])), torch.tensor([0.0]), obs,
                 torch.tensor([False]))
    assert agent.actor(obs)[0, 2, 0].item() == 0.0
    # delta > 0: moves by alpha * (x - theta), whatever delta's size
    agent.update(obs, ParamAction(torch.tensor([2]), torch.tensor([[50.0]])), torch.tensor([10.0]), obs,
                 torch.tensor([False]))
    assert agent.actor(obs)[0, 2, 0].item() == pytest.approx(0.1 * 50.0)


def test_each_runs_update_depends_only_on_its_own_transition():
    obs = torch.ones(3, 1)
    actions = ParamAction(torch.tensor([0, 1, 2]), torch.tensor([[5.0], [-7.0], [9.0]]))
    rewards = torch.tensor([1.0, 0.5, -0.3])
    batched = make_agent(runs=3, theta_init="uniform", generator=torch.Generator().manual_seed(0))
    init = {k: v.clone() for k, v in batched.state_dict().items()}
    batched.update(obs, actions, rewards, obs, torch.zeros(3, dtype=torch.bool))
    for r in range(3):
        single = make_agent(runs=1)
        single.load_state_dict({k: v[r:r + 1].clone() for k, v in init.items()})
        single.update(obs[r:r + 1], ParamAction(actions.action[r:r + 1], actions.param[r:r + 1]), rewards[r:r + 1],
                      obs[r:r + 1], torch.zeros(1, dtype=torch.bool))
        for k, v in single.state_dict().items():
            assert torch.allclose(v[0], batched.state_dict()[k][r], atol=1e-6), k


def test_terminal_transition_does_not_bootstrap():
    agent = make_agent()
    set_tabular(agent, [1.0, 4.0, 0.0], 3.0, [0.0, 0.0, 0.0])
    obs = torch.ones(1, 1)
    upd = agent.update(obs, ParamAction(torch.tensor([0]), torch.tensor([[0.0]])), torch.tensor([2.0]), obs,
                       torch.tensor([True]))
    assert upd.q_error.item() == pytest.approx(2.0 - 1.0)
    assert upd.td_error.item() == pytest.approx(2.0 - 3.0)


def test_act_samples_softmax_action_and_gaussian_parameter_around_theta():
    agent = make_agent(runs=4000)
    with torch.no_grad():
        agent.qhead.layers[0].weight[:] = torch.tensor([0.0, 1.0, 0.0])
        agent.actor.layers[0].weight[:] = torch.tensor([0.0, 30.0, 0.0])
    explorer = FixedExplorer(4000, 3, 1, beta=2.0, sigma=5.0)
    decision, theta = agent.act(torch.ones(4000, 1), explorer, torch.Generator().manual_seed(0))
    p = torch.softmax(torch.tensor([0.0, 2.0, 0.0]), 0)
    assert torch.allclose(decision.probs[0], p, atol=1e-6)
    freq = torch.bincount(decision.action.action, minlength=3).float() / 4000
    assert torch.allclose(freq, p, atol=0.03)
    chosen = decision.action.param[decision.action.action == 1, 0]
    assert abs(chosen.mean().item() - 30.0) < 0.5 and abs(chosen.std().item() - 5.0) < 0.4
    assert bool((decision.sigma == 5.0).all()) and theta.shape == (4000, 3, 1)


@pytest.mark.parametrize("kwargs, message", [
    ({"gamma": 1.5}, r"agent.gamma must be a finite number in \[0, 1\], got 1.5"),
    ({"alpha_q": -0.1}, "agent.alpha_q must be a finite number >= 0, got -0.1"),
    ({"actor_rule": "sometimes"}, "agent.actor_rule must be one of"),
    ({"theta_init": "middle"}, "agent.theta_init must be a number or 'uniform'"),
])
def test_bad_agent_arguments_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        make_agent(**kwargs)
