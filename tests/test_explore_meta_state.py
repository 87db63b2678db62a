"""State-specific meta-learning: per-state beta, per-state-action sigma, and how observations pick a memory."""

import pytest
import torch

from torchparam.errors import ConfigError
from torchparam.explore.base import Transition
from torchparam.explore.meta import MetaExplorer
from torchparam.explore.meta_state import MetaStateExplorer, observation_hash
from torchparam.spaces import ParamAction, ParamActionSpace

NO = torch.tensor([False, False])


def transition(obs, action, reward):
    return Transition(obs, ParamAction(torch.as_tensor(action), torch.zeros(len(action), 1)), torch.as_tensor(reward),
                      obs, NO[: len(action)], NO[: len(action)])


@pytest.mark.parametrize("reading, long_average", [("direct", "r_bar"), ("integrated", "r_bar"), ("integrated", "r")])
def test_one_state_with_per_state_sigma_equals_the_meta_explorer(reading, long_average):
    kw = dict(reading=reading, long_average=long_average, tau1=3.0, tau2=7.0, mu=0.5, b0=2.0, slope=1.5, g=2.0,
              sigma_max=20.0, sigma_zero=1.0)
    meta = MetaExplorer(2, 3, 1, **kw)
    state = MetaStateExplorer(2, 3, 1, states=1, sigma_per_action=False, **kw)
    g = torch.Generator().manual_seed(0)
    obs = torch.ones(2, 1)
    for _ in range(50):
        q = torch.randn(2, 3, generator=g)
        a, b = meta(obs, q), state(obs, q)
        assert torch.allclose(a.logits, b.logits) and torch.allclose(a.sigma, b.sigma) and torch.equal(a.beta, b.beta)
        t = transition(obs, torch.randint(3, (2,), generator=g), torch.rand(2, generator=g) * 3)
        meta.observe(t), state.observe(t)
    assert torch.allclose(meta.m, state.m[:, 0])


def test_only_the_visited_state_and_action_learn():
    ex = MetaStateExplorer(2, 3, 1, states=4, reading="integrated", mu=1.0)
    obs = torch.eye(4)[[1, 3]]
    ex.observe(transition(obs, [2, 0], [1.0, 2.0]))
    changed = ex.m != 0
    assert changed.tolist() == [[False, True, False, False], [False, False, False, True]]
    changed_sa = ex.m_sa != 0
    assert changed_sa.sum().item() == 2 and bool(changed_sa[0, 1, 2]) and bool(changed_sa[1, 3, 0])


def test_a_reward_drop_widens_sigma_only_for_that_state_and_action():
    ex = MetaStateExplorer(1, 2, 1, states=2, reading="direct", tau1=2.0, tau2=20.0, mu=1.0, g=5.0)
    s0, s1 = torch.eye(2)[[0]], torch.eye(2)[[1]]
    for _ in range(30):  # both states do well with both actions
        for s in (s0, s1):
            for a in (0, 1):
                ex.observe(transition(s, [a], [1.0]))
    before = {(s, a): ex.sigma_of(torch.tensor([s]))[0, a].item() for s in (0, 1) for a in (0, 1)}
    for _ in range(5):  # then action 1 fails in state 0
        ex.observe(transition(s0, [1], [0.0]))
    after = {(s, a): ex.sigma_of(torch.tensor([s]))[0, a].item() for s in (0, 1) for a in (0, 1)}
    assert after[(0, 1)] > 5 * before[(0, 1)]
    assert after[(0, 0)] == before[(0, 0)] and after[(1, 1)] == before[(1, 1)] and after[(1, 0)] == before[(1, 0)]
    assert ex(s0, torch.zeros(1, 2)).beta.item() < ex(s1, torch.zeros(1, 2)).beta.item()  # beta(s0) fell alone


def test_onehot_observations_index_their_memory_and_must_fit():
    ex = MetaStateExplorer(3, 2, 1, states=4, state_id="onehot")
    assert ex.state_of(torch.eye(4)[[2, 0, 3]]).tolist() == [2, 0, 3]
    assert ex.state_of(torch.eye(3)[[2, 0, 1]]).tolist() == [2, 0, 1]  # shorter one-hot vectors are fine
    with pytest.raises(ConfigError, match="one-hot observations of length <= explorer.states = 4, got shape"):
        ex.state_of(torch.eye(5)[[0, 1, 2]])
    with pytest.raises(ConfigError, match="not one-hot"):
        ex.state_of(torch.rand(3, 4))


def test_hash_gives_equal_cells_equal_memories_deterministically():
    x = torch.tensor([[0.1234, -2.0, 5.0], [0.1234004, -2.0, 5.0], [0.125, -2.0, 5.0]])
    h = observation_hash(x, 1e-3)
    assert h[0] == h[1] and h[0] != h[2]
    assert torch.equal(h, observation_hash(x.clone(), 1e-3))
    assert observation_hash(x[:, [1, 0, 2]], 1e-3)[0] != h[0]  # the order of features matters
    ex = MetaStateExplorer(3, 2, 1, states=7, state_id="hash")
    assert torch.equal(ex.state_of(x), torch.remainder(h, 7))


def test_table_learns_one_memory_per_context_in_order_of_first_visit():
    features = torch.randn(6, 5, generator=torch.Generator().manual_seed(0))
    ex = MetaStateExplorer(2, 2, 1, states=5, state_id="table")
    order = [[3, 3], [1, 0], [3, 2], [4, 0], [0, 1], [2, 4]]  # context per step, per run
    ids = [ex.state_of(features[c], learn=True).tolist() for c in order[:2]]
    used, keys = ex.used.clone(), ex.keys.clone()
    assert ex.state_of(features[[4, 4]]).tolist() == torch.remainder(observation_hash(features[[4, 4]], 1e-3),
                                                                      5).tolist()  # unseen: the fallback
    assert torch.equal(ex.used, used) and torch.equal(ex.keys, keys)  # a lookup enters nothing, table not full
    ids += [ex.state_of(features[c], learn=True).tolist() for c in order[2:]]
    assert [i[0] for i in ids] == [0, 1, 0, 2, 3, 4]       # run 0: contexts 3, 1, 4, 0, 2 in first-visit order
    assert [i[1] for i in ids] == [0, 1, 2, 1, 3, 4]       # run 1: its own table
    assert bool(ex.used.all())
    sixth = ex.state_of(features[[5, 5]], learn=True)      # the table is full: hash mod states
    assert torch.equal(sixth, torch.remainder(observation_hash(features[[5, 5]], 1e-3), 5))
    assert ex.state_of(features[[3, 1]]).tolist() == [0, 3]  # lookups do not change the table


def test_auto_reads_onehot_rows_and_learns_ids_for_features():
    ex = MetaStateExplorer(2, 2, 1, states=8)
    assert ex.state_of(torch.eye(8)[[5, 6]]).tolist() == [5, 6]
    f = torch.tensor([[0.3, 0.7], [0.3, 0.7]])
    assert ex.state_of(f, learn=True).tolist() == [0, 0]
    # decided per step, not per row: one row that is not one-hot sends both to the table
    mixed = torch.stack([torch.eye(8)[5], torch.full((8,), 0.3)])
    assert ex.state_of(mixed, learn=True).tolist() == [1, 1]  # two new cells, each run's second memory


def test_act_enters_new_cells_and_observe_updates_the_memory_act_used():
    ex = MetaStateExplorer(2, 3, 1, states=4, state_id="table", reading="integrated", mu=1.0)
    from torchparam.spaces import ParamActionSpace

    space = ParamActionSpace.uniform(3, 1, -1.0, 1.0)
    obs = torch.tensor([[0.5, 0.5], [0.9, 0.1]])
    d = ex.act(obs, torch.zeros(2, 3), torch.zeros(2, 3, 1), space, torch.Generator().manual_seed(0))
    assert ex.used[:, 0].all() and not ex.used[:, 1:].any()
    ex.observe(Transition(obs, d.action, torch.ones(2), obs, NO, NO))
    assert (ex.m[:, 0] != 0).all() and (ex.m[:, 1:] == 0).all() and ex.stats()["meta/state"].tolist() == [0.0, 0.0]


def test_state_dict_round_trip_keeps_memories_and_table():
    ex = MetaStateExplorer(2, 2, 1, states=3, state_id="table", reading="integrated")
    g = torch.Generator().manual_seed(1)
    for _ in range(20):
        obs = torch.randint(3, (2, 1), generator=g).float()
        ex.observe(transition(obs, torch.randint(2, (2,), generator=g), torch.rand(2, generator=g)))
    other = MetaStateExplorer(2, 2, 1, states=3, state_id="table", reading="integrated")
    other.load_state_dict(ex.state_dict())
    obs = torch.tensor([[2.0], [0.0]])
    assert torch.equal(other(obs, torch.ones(2, 2)).sigma, ex(obs, torch.ones(2, 2)).sigma)
    assert torch.equal(other(obs, torch.ones(2, 2)).beta, ex(obs, torch.ones(2, 2)).beta)
    for name in ("r_short", "r_long", "m", "r_short_sa", "r_long_sa", "m_sa", "keys", "used", "visits"):
        assert name in ex.state_dict() and torch.equal(getattr(other, name), getattr(ex, name)), name
    assert bool((ex.m != 0).any()) and bool(ex.used.any())  # the memories compared are not all zeros


@pytest.mark.parametrize("kwargs, message", [
    ({"states": 0}, "explorer.states must be a positive integer, got 0"),
    ({"state_id": "pca"}, "explorer.state_id must be one of"),
    ({"resolution": 0.0}, "explorer.resolution must be a finite number > 0, got 0.0"),
    ({"reading": "both"}, "explorer.reading must be one of"),
    ({"tau1": -1.0}, "explorer.tau1 must be a finite number >= 1, got -1.0"),
    ({"sigma_zero": 30.0}, "explorer.sigma_zero must lie in (0, explorer.sigma_max = 20.0], got 30.0"),
    ({"choice": "greedy"}, "explorer.choice must be one of"),
    ({"choice": "epsilon", "epsilon_final": 1.5}, "explorer.epsilon_final must be"),
    ({"choice": "epsilon", "epsilon_episodes": -1}, "explorer.epsilon_episodes"),
    ({"random_params": True}, "it needs explorer.choice=epsilon, got explorer.choice=softmax"),
])
def test_bad_values_raise_naming_the_key(kwargs, message):
    with pytest.raises(ValueError) as err:
        MetaStateExplorer(1, 2, 1, **kwargs)
    assert message in str(err.value)


# ---- choice=epsilon: the epsilon-greedy choice, the parameters at sigma(s, a) of the chosen action


def test_epsilon_choice_anneals_per_episode_and_draws_at_the_chosen_actions_state_width():
    """Draw for draw against a restatement, with two states whose widths differ by action."""
    space = ParamActionSpace.uniform(2, 1, -1.0, 1.0)
    ex = MetaStateExplorer(2, 2, 1, states=2, choice="epsilon", epsilon_initial=0.8, epsilon_final=0.2,
                           epsilon_episodes=2, reading="direct", tau1=1.0, tau2=4.0, mu=1.0, g=2.0,
                           sigma_max=0.5, sigma_zero=0.2)
    s0, s1 = torch.tensor([[1.0, 0.0], [1.0, 0.0]]), torch.tensor([[0.0, 1.0], [0.0, 1.0]])
    ex.observe(transition(s1, [1, 1], [-1.0, -1.0]))  # only (s1, a1) learns: its width widens
    q = torch.tensor([[0.0, 1.0], [1.0, 0.0]])
    theta = torch.tensor([[[0.1], [0.2]], [[0.3], [0.4]]])
    for episode in range(3):
        eps = 0.8 + (0.2 - 0.8) * min(episode / 2, 1.0)
        for obs in (s0, s1):
            probs = ex(obs, q).logits.exp()
            assert torch.allclose(probs, torch.tensor([[eps / 2, 1 - eps / 2], [1 - eps / 2, eps / 2]]))
            gen, mine = torch.Generator().manual_seed(episode), torch.Generator().manual_seed(episode)
            d = ex.act(obs, q, theta, space, gen)
            explore = torch.rand(2, generator=mine) < eps
            action = torch.where(explore, torch.randint(0, 2, (2,), generator=mine), q.argmax(1))
            width = ex.sigma_of(obs.argmax(1))[torch.arange(2), action]
            center = theta[torch.arange(2), action]
            param = (center + width[:, None] * torch.randn(2, 1, generator=mine)).clamp(-1.0, 1.0)
            assert torch.equal(d.action.action, action) and torch.allclose(d.action.param, param)
            assert torch.allclose(d.sigma, width[:, None]) and bool(torch.isinf(d.beta).all())
        no, yes = torch.tensor([False, False]), torch.tensor([True, True])
        ex.observe(Transition(s0, ParamAction(torch.tensor([0, 0]), torch.zeros(2, 1)), torch.zeros(2), s0, yes, no))
        after = 0.8 + (0.2 - 0.8) * min((episode + 1) / 2, 1.0)  # one more episode done
        assert torch.allclose(ex.stats()["explore/epsilon"], torch.full((2,), after))
    assert ex.episodes.tolist() == [3, 3]
    wide, narrow = ex.sigma_of(torch.tensor([1, 1]))[0], ex.sigma_of(torch.tensor([0, 0]))[0]
    assert wide[1] > narrow[1]  # the widened (s1, a1) is the width its draws used above


def test_epsilon_choice_random_params_uniform_on_random_choices_and_old_checkpoints_load():
    space = ParamActionSpace.uniform(2, 1, -1.0, 1.0)
    ex = MetaStateExplorer(4000, 2, 1, states=1, choice="epsilon", epsilon_initial=0.5, epsilon_final=0.5,
                           random_params=True, sigma_max=0.5, sigma_zero=0.1)
    obs, q = torch.ones(4000, 1), torch.tensor([[0.0, 1.0]]).expand(4000, 2)
    d = ex.act(obs, q, torch.full((4000, 2, 1), 0.4), space, torch.Generator().manual_seed(1))
    mine = torch.Generator().manual_seed(1)
    explore = torch.rand(4000, generator=mine) < 0.5
    greedy, spread = d.action.param[~explore, 0], d.action.param[explore, 0]
    assert abs(greedy.mean().item() - 0.4) < 0.01 and abs(greedy.std().item() - 0.1) < 0.01  # N(0.4, G(0)^2)
    assert abs(spread.mean().item()) < 0.05 and abs(spread.std().item() - 2 / 12 ** 0.5) < 0.03  # U(-1, 1)
    old = MetaStateExplorer(2, 2, 1, states=3)
    old.observe(transition(torch.eye(3)[:2], [0, 1], [1.0, 2.0]))
    state = {k: v for k, v in old.state_dict().items() if k not in ("epsilon_initial", "epsilon_final", "episodes")}
    new = MetaStateExplorer(2, 2, 1, states=3, choice="epsilon", epsilon_final=0.05)
    new.load_state_dict(state)
    assert torch.allclose(new.epsilon_final, torch.tensor([0.05, 0.05])) and new.episodes.tolist() == [0, 0]
    assert torch.equal(new.m, old.m) and torch.equal(new.m_sa, old.m_sa)


def test_softmax_choice_draws_as_before_the_option_and_counts_no_episodes():
    """The numbers the explorer drew before choice existed (the code of 19ed260, same seed and inputs)."""
    space = ParamActionSpace.uniform(3, 1, -1.0, 1.0)
    a = MetaStateExplorer(2, 3, 1, states=2, sigma_max=0.5, sigma_zero=0.2)
    obs, q = torch.eye(2), torch.tensor([[0.0, 0.5, 0.2], [0.3, 0.1, 0.0]])
    theta = torch.tensor([[[0.1], [0.2], [0.3]], [[0.4], [0.5], [0.6]]])
    gen = torch.Generator().manual_seed(4)
    before = [([2, 0], [0.014796, 0.580786]), ([1, 2], [0.026249, 0.544851]), ([1, 0], [0.127697, 0.493629])]
    for action, param in before:
        d = a.act(obs, q, theta, space, gen)
        assert d.action.action.tolist() == action
        assert torch.allclose(d.action.param.flatten(), torch.tensor(param), atol=1e-6)
        assert torch.allclose(d.probs, torch.softmax(5.0 * q, dim=1))  # beta(s) = b0 = 5 at m = 0
    a.observe(Transition(obs, d.action, torch.ones(2), obs, torch.tensor([True, True]), torch.tensor([False, False])))
    assert a.episodes.tolist() == [0, 0] and "explore/epsilon" not in a.stats()


@pytest.mark.parametrize("terminated, truncated", [([True, False], [False, False]), ([False, False], [False, True])])
def test_epsilon_choice_counts_terminated_and_truncated_episodes_alike(terminated, truncated):
    ex = MetaStateExplorer(2, 2, 1, states=1, choice="epsilon", epsilon_initial=1.0, epsilon_final=0.0,
                           epsilon_episodes=4)
    obs = torch.ones(2, 1)
    ex.observe(Transition(obs, ParamAction(torch.tensor([0, 1]), torch.zeros(2, 1)), torch.zeros(2), obs,
                          torch.tensor(terminated), torch.tensor(truncated)))
    ended = [t or u for t, u in zip(terminated, truncated)]
    assert ex.episodes.tolist() == [int(e) for e in ended]
    assert ex.stats()["explore/epsilon"].tolist() == [0.75 if e else 1.0 for e in ended]  # 1 - 1/4 per episode


def test_one_state_epsilon_choice_equals_the_meta_explorers():
    kw = dict(reading="integrated", tau1=3.0, tau2=7.0, mu=0.5, g=2.0, sigma_max=0.5, sigma_zero=0.2,
              choice="epsilon", epsilon_initial=0.9, epsilon_final=0.1, epsilon_episodes=5, random_params=True)
    meta, state = MetaExplorer(3, 2, 1, **kw), MetaStateExplorer(3, 2, 1, states=1, sigma_per_action=False, **kw)
    space = ParamActionSpace.uniform(2, 1, -1.0, 1.0)
    g, ga, gb = torch.Generator().manual_seed(0), torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    obs, theta = torch.ones(3, 1), torch.zeros(3, 2, 1)
    for _ in range(30):
        q = torch.randn(3, 2, generator=g)
        a, b = meta.act(obs, q, theta, space, ga), state.act(obs, q, theta, space, gb)
        assert torch.equal(a.action.action, b.action.action) and torch.allclose(a.action.param, b.action.param)
        assert torch.allclose(a.sigma, b.sigma) and torch.allclose(a.probs, b.probs)
        reward, done = torch.randn(3, generator=g), torch.rand(3, generator=g) < 0.3
        for ex in (meta, state):
            ex.observe(Transition(obs, a.action, reward, obs, done, torch.zeros(3, dtype=torch.bool)))
        assert torch.equal(meta.episodes, state.episodes) and torch.allclose(meta.epsilon_now(), state.epsilon_now())
    assert int(meta.episodes.sum()) > 10  # the schedule moved
