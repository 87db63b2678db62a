"""The multi-pass P-DQN learner: run independence, learning on tiny tasks, options and errors."""

from __future__ import annotations

import copy

import pytest
import torch

from torchparam.envs.base import StepResult, TensorEnv
from torchparam.errors import ConfigError
from torchparam.learners import Experience, PDQNLearner, evaluate_greedy
from torchparam.spaces import ParamActionSpace

pytestmark = pytest.mark.usefixtures("one_thread")

SMALL = dict(hidden=(32,), actor_hidden=(32,), batch_size=32, replay_capacity=500, learning_starts=32)


class PeakTask(TensorEnv):
    """One state; action 1 pays ``1 - (x - 0.5)^2``, the others 0.2; episodes of one step."""

    def __init__(self, runs: int):
        self.runs, self.obs_dim = runs, 2
        self.space = ParamActionSpace.uniform(3, 1, -1.0, 1.0)

    def reset(self, generator=None):
        return torch.ones(self.runs, 2)

    def step(self, action, generator=None):
        reward = torch.where(action.action == 1, 1 - (action.param[:, 0] - 0.5) ** 2, torch.full((self.runs,), 0.2))
        obs, yes = torch.ones(self.runs, 2), torch.ones(self.runs, dtype=torch.bool)
        return StepResult(obs, reward, yes, ~yes, obs, {})


def _train(learner: PDQNLearner, env: TensorEnv, steps: int, seed: int = 0) -> None:
    gen = torch.Generator().manual_seed(seed)
    obs = env.reset(gen)
    for _ in range(steps):
        act = learner.act(obs, gen)
        res = env.step(act, gen)
        learner.observe(Experience(obs, act.action, act.param, res.reward, res.next_obs, res.terminated,
                                   res.truncated))
        learner.update(gen)
        obs = res.obs


def _learner(runs: int, **kw) -> PDQNLearner:
    opts = dict(SMALL, epsilon_episodes=100, random_params=True, lr_q=3e-3, lr_actor=3e-3, gamma=0.0, ou_sigma=0.1)
    opts.update(kw)
    return PDQNLearner(runs, 2, ParamActionSpace.uniform(3, 1, -1.0, 1.0), generator=torch.Generator().manual_seed(0),
                       **opts)


def test_learns_the_best_action_and_its_parameter():
    learner = _learner(2)
    _train(learner, PeakTask(2), 400)
    act = learner.act(torch.ones(2, 2), explore=False)
    assert act.action.tolist() == [1, 1]
    assert (act.param[:, 0] - 0.5).abs().max() < 0.15
    returns = evaluate_greedy(learner, PeakTask(2), 5)
    assert returns.shape == (2, 5) and bool((returns > 0.97).all())


class BrakeTask(PeakTask):
    """Action 1 has no parameter (gym-hybrid's brake) and pays 0.9; action 0 ``0.7 - (x - 0.5)^2``; action 2 0.2."""

    def __init__(self, runs: int):
        super().__init__(runs)
        self.space = ParamActionSpace(-torch.ones(3, 1), torch.ones(3, 1), sizes=[1, 0, 1])

    def step(self, action, generator=None):
        x = action.param[:, 0]
        reward = torch.where(action.action == 1, torch.full_like(x, 0.9),
                             torch.where(action.action == 0, 0.7 - (x - 0.5) ** 2, torch.full_like(x, 0.2)))
        obs, yes = torch.ones(self.runs, 2), torch.ones(self.runs, dtype=torch.bool)
        return StepResult(obs, reward, yes, ~yes, obs, {})


@pytest.mark.parametrize("search", [0, 4])
def test_learns_an_action_without_parameters(search):
    task = BrakeTask(2)
    opts = dict(SMALL, epsilon_episodes=100, random_params=True, lr_q=3e-3, lr_actor=3e-3, gamma=0.0, ou_sigma=0.1)
    learner = PDQNLearner(2, 2, task.space, param_sizes=[1, 0, 1], actor_search=search,
                          generator=torch.Generator().manual_seed(0), **opts)
    assert learner.last_params.shape == (2, 2)  # the brake owns no slot of the all-actions vector
    _train(learner, task, 400)
    q = learner.q_values(learner.q, torch.ones(2, 1, 2), learner.actor(torch.ones(2, 1, 2)))[:, 0]
    assert learner.act(torch.ones(2, 2), explore=False).action.tolist() == [1, 1]
    assert (q[:, 1] - 0.9).abs().max() < 0.1 and (q[:, 0] - 0.7).abs().max() < 0.15


def test_the_executed_parameters_are_stored_whatever_the_slot_layout():
    """Sizes [1, 2] (P = 2): action 0's one slot is entry 0 of the vector and its unused second slot must not
    overwrite it; the other action's entries keep the actor's last parameters."""
    space = ParamActionSpace(-torch.ones(2, 2), torch.ones(2, 2), sizes=[1, 2])
    learner = PDQNLearner(2, 2, space, param_sizes=[1, 2], hidden=(8,), actor_hidden=(8,))
    stored = []
    learner.replay.add = stored.append
    learner.last_params.copy_(torch.tensor([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]))
    yes = torch.ones(2, dtype=torch.bool)
    learner.observe(Experience(torch.zeros(2, 2), torch.tensor([0, 1]), torch.tensor([[0.9, 0.0], [-0.7, -0.8]]),
                               torch.zeros(2), torch.zeros(2, 2), yes, ~yes))
    torch.testing.assert_close(stored[0].params, torch.tensor([[0.9, 0.2, 0.3], [0.4, -0.7, -0.8]]))
    torch.testing.assert_close(learner.last_params, torch.tensor([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]))  # untouched


def test_candidate_values_are_q_values_of_every_state_candidate_pair():
    for multipass in (True, False):
        learner = _learner(2, multipass=multipass)
        gen = torch.Generator().manual_seed(7)
        obs, params = torch.randn(2, 3, 2, generator=gen), torch.randn(2, 3, 5, 3, generator=gen)
        got = learner.candidate_values(learner.q, obs, params)
        want = torch.stack([learner.q_values(learner.q, obs, params[:, :, c]) for c in range(5)], dim=2)
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5, msg=f"multipass={multipass}")
        assert not got.requires_grad


def test_cacla_rule_learns_the_parameter_too():
    learner = _learner(1, actor_rule="cacla")
    _train(learner, PeakTask(1), 400)
    act = learner.act(torch.ones(1, 2), explore=False)
    assert act.action.tolist() == [1] and abs(act.param[0, 0].item() - 0.5) < 0.2


class TwoPeakTask(PeakTask):
    """Action 1 pays 0.6 at x = -0.6 and 1.0 at x = 0.6, nothing between; the others 0.2."""

    def step(self, action, generator=None):
        x = action.param[:, 0]
        peaks = torch.maximum(0.6 - 8 * (x + 0.6) ** 2, 1.0 - 8 * (x - 0.6) ** 2).clamp(min=0)
        reward = torch.where(action.action == 1, peaks, torch.full((self.runs,), 0.2))
        obs, yes = torch.ones(self.runs, 2), torch.ones(self.runs, dtype=torch.bool)
        return StepResult(obs, reward, yes, ~yes, obs, {})


@pytest.mark.parametrize("multipass", [True, False])
def test_search_moves_each_action_toward_its_best_draw_where_it_beats_the_actor(multipass):
    """A hand-made Q: the direction of every slot against the draws, restated loop by loop.

    Multi-pass, action k's value sees only its slots, -(x_k - t_k)^2. Single pass it sees all of them
    (action 1's value also falls with action 0's slots), so each action's draws keep the actor's other slots.
    """
    space = ParamActionSpace(torch.tensor([[-1.0, -1.0], [0.0, 0.0]]), torch.tensor([[1.0, 1.0], [2.0, 2.0]]),
                             sizes=[2, 1])
    learner = PDQNLearner(2, 3, space, param_sizes=[2, 1], actor_search=5, multipass=multipass)
    goal = torch.tensor([0.5, -0.5, 1.5])  # slots: action 0 owns 0 and 1, action 1 owns 2
    coupling = 0.0 if multipass else 0.3

    def value(params):  # [..., W] -> [..., K]
        d = (params - goal) ** 2
        return -torch.stack([d[..., 0] + d[..., 1], d[..., 2] + coupling * (params[..., 0] - 1.0) ** 2], dim=-1)

    learner.candidate_values = lambda net, obs, params: value(params)
    x = torch.tensor([[[0.4, -0.4, 1.4], [-1.0, 1.0, 0.0]], [[0.5, -0.5, 1.5], [0.9, 0.0, 2.0]]])  # [R, B, W]
    got = learner.search_direction(torch.zeros(2, 2, 3), x, torch.Generator().manual_seed(3))
    draws = torch.rand(2, 2, 5, 3, generator=torch.Generator().manual_seed(3))
    low, high = torch.tensor([-1.0, -1.0, 0.0]), torch.tensor([1.0, 1.0, 2.0])
    cand = low + draws * (high - low)
    for r in range(2):
        for b in range(2):
            for k, slots in enumerate(([0, 1], [2])):
                tried = []
                for j in range(5):
                    c = x[r, b].clone()
                    c[slots] = cand[r, b, j, slots]
                    tried.append(float(value(c)[k]))
                best = max(range(5), key=tried.__getitem__)
                own = float(value(x[r, b])[k])
                want = max(tried[best] - own, 0.0) * (cand[r, b, best, slots] - x[r, b, slots])
                torch.testing.assert_close(got[r, b, slots], want)
    assert got[1, 0].abs().max() == 0  # the actor already at the peak: no draw beats it
    assert got.abs().sum() > 0


def test_search_with_sigma_draws_around_the_actor_within_the_bounds():
    """``search_sigma``: candidates ``clip(x + sigma N(0, 1))``, each action toward its best, restated."""
    space = ParamActionSpace(torch.tensor([[-1.0, -1.0], [0.0, 0.0]]), torch.tensor([[1.0, 1.0], [2.0, 2.0]]),
                             sizes=[2, 1])
    learner = PDQNLearner(2, 3, space, param_sizes=[2, 1], actor_search=5, search_sigma=0.7)
    goal = torch.tensor([0.5, -0.5, 1.5])

    def value(params):  # [..., W] -> [..., K]
        d = (params - goal) ** 2
        return -torch.stack([d[..., 0] + d[..., 1], d[..., 2]], dim=-1)

    learner.candidate_values = lambda net, obs, params: value(params)
    x = torch.tensor([[[0.9, -0.9, 1.9], [-1.0, 1.0, 0.0]], [[0.5, -0.5, 1.5], [0.2, 0.0, 0.1]]])  # [R, B, W]
    got = learner.search_direction(torch.zeros(2, 2, 3), x, torch.Generator().manual_seed(4))
    noise = torch.randn(2, 2, 5, 3, generator=torch.Generator().manual_seed(4))
    low, high = torch.tensor([-1.0, -1.0, 0.0]), torch.tensor([1.0, 1.0, 2.0])
    cand = torch.minimum(torch.maximum(x.unsqueeze(2) + 0.7 * noise, low), high)
    assert (cand == high).any() and (cand == low).any()  # the clip is exercised
    for r in range(2):
        for b in range(2):
            for k, slots in enumerate(([0, 1], [2])):
                tried = [float(value(cand[r, b, j])[k]) for j in range(5)]
                best = max(range(5), key=tried.__getitem__)
                want = max(tried[best] - float(value(x[r, b])[k]), 0.0) * (cand[r, b, best, slots] - x[r, b, slots])
                torch.testing.assert_close(got[r, b, slots], want)
    assert got[1, 0].abs().max() == 0 and got.abs().sum() > 0


def test_search_uniform_replaces_the_last_local_draws_with_uniform_ones():
    """``search_uniform=U``: the first M - U draws around the actor, then U uniform in the bounds, restated."""
    space = ParamActionSpace(torch.tensor([[-1.0, -1.0], [0.0, 0.0]]), torch.tensor([[1.0, 1.0], [2.0, 2.0]]),
                             sizes=[2, 1])
    learner = PDQNLearner(2, 3, space, param_sizes=[2, 1], actor_search=5, search_sigma=0.1, search_uniform=2)
    goal = torch.tensor([-0.8, 0.8, 0.2])  # far from the actor: only a uniform draw can come near it

    def value(params):  # [..., W] -> [..., K]
        d = (params - goal) ** 2
        return -torch.stack([d[..., 0] + d[..., 1], d[..., 2]], dim=-1)

    learner.candidate_values = lambda net, obs, params: value(params)
    x = torch.tensor([[[0.9, -0.9, 1.9], [0.5, -0.5, 1.5]], [[0.8, -0.7, 1.8], [0.6, -0.6, 1.7]]])  # [R, B, W]
    got = learner.search_direction(torch.zeros(2, 2, 3), x, torch.Generator().manual_seed(4))
    gen = torch.Generator().manual_seed(4)
    noise = torch.randn(2, 2, 5, 3, generator=gen)
    far = torch.rand(2, 2, 2, 3, generator=gen)
    low, high = torch.tensor([-1.0, -1.0, 0.0]), torch.tensor([1.0, 1.0, 2.0])
    near = torch.minimum(torch.maximum(x.unsqueeze(2) + 0.1 * noise[:, :, :3], low), high)
    cand = torch.cat([near, low + far * (high - low)], dim=2)
    picked_far = 0
    for r in range(2):
        for b in range(2):
            for k, slots in enumerate(([0, 1], [2])):
                tried = [float(value(cand[r, b, j])[k]) for j in range(5)]
                best = max(range(5), key=tried.__getitem__)
                picked_far += best >= 3
                want = max(tried[best] - float(value(x[r, b])[k]), 0.0) * (cand[r, b, best, slots] - x[r, b, slots])
                torch.testing.assert_close(got[r, b, slots], want)
    assert picked_far > 0  # a far draw won somewhere: the uniform part is exercised


def test_search_uniform_needs_sigma_and_at_most_m_draws():
    space = ParamActionSpace.uniform(2, 1, -1.0, 1.0)
    with pytest.raises(ConfigError, match="search_uniform: expected 0, or at most actor_search .*, got 2"):
        PDQNLearner(1, 2, space, actor_search=4, search_uniform=2)  # uniform already: nothing to mix
    with pytest.raises(ConfigError, match="search_uniform: expected .* at most actor_search \\(4\\).*, got 5"):
        PDQNLearner(1, 2, space, actor_search=4, search_sigma=0.3, search_uniform=5)
    with pytest.raises(ConfigError, match="search_uniform must be"):
        PDQNLearner(1, 2, space, actor_search=4, search_sigma=0.3, search_uniform=-1)


def test_search_weight_scales_the_search_term_and_leaves_the_gradient_term():
    """The actor's gradient is linear in the ascent: grad(3) - grad(1) == 2 (grad(2) - grad(1))."""
    grads = {}
    for weight in (1.0, 2.0, 3.0):
        learner = _learner(1, actor_search=4, search_sigma=0.5, search_weight=weight, clip_grad=0.0,
                           learning_starts=32)
        _feed_one(learner, 32)
        learner.update(torch.Generator().manual_seed(5))
        grads[weight] = torch.cat([p.grad.flatten() for p in learner.actor.parameters()])
    search_part = grads[2.0] - grads[1.0]
    assert search_part.abs().max() > 1e-4 * grads[1.0].abs().max()  # the weight changes the step
    torch.testing.assert_close(grads[3.0] - grads[1.0], 2 * search_part, rtol=1e-3, atol=1e-7)
    assert (grads[1.0] - search_part).abs().max() > 1e-4 * grads[1.0].abs().max()  # the gradient term stays


def _one_experience(data: torch.Generator) -> Experience:
    return Experience(torch.rand(1, 2, generator=data), torch.randint(0, 3, (1,), generator=data),
                      torch.rand(1, 1, generator=data) * 2 - 1, torch.rand(1, generator=data),
                      torch.rand(1, 2, generator=data), torch.rand(1, generator=data) < 0.3,
                      torch.zeros(1, dtype=torch.bool))


def _feed_one(learner: PDQNLearner, steps: int) -> None:
    data = torch.Generator().manual_seed(3)
    for _ in range(steps):
        learner.observe(_one_experience(data))


@pytest.mark.parametrize("search, near", [(0, -0.6), (16, 0.6)])
def test_search_leaves_a_local_peak_where_the_gradient_stays(search, near):
    """Started on the lower peak, the gradient rule stays there; the draws find the higher one."""
    learner = _learner(1, actor_search=search, epsilon_episodes=50)
    learner.set_initial_params(torch.tensor([0.0, -0.6, 0.0]))
    _train(learner, TwoPeakTask(1), 600)
    act = learner.act(torch.ones(1, 2), explore=False)
    assert act.action.tolist() == [1] and abs(act.param[0, 0].item() - near) < 0.15


def _feed(learner: PDQNLearner, data_seed: int, change_run1: bool, steps: int = 150) -> None:
    data = torch.Generator().manual_seed(data_seed)
    draws = torch.Generator().manual_seed(7)
    for i in range(steps):
        obs = torch.rand(2, 2, generator=data)
        action = torch.randint(0, 3, (2,), generator=data)
        param = torch.rand(2, 1, generator=data) * 2 - 1
        reward = torch.rand(2, generator=data)
        term = torch.rand(2, generator=data) < 0.2
        if change_run1:  # run 1 sees other numbers
            obs[1], reward[1], param[1] = obs[1] * 3 + 1, reward[1] * -5, -param[1]
        learner.observe(Experience(obs, action, param, reward, torch.rand(2, 2, generator=data), term,
                                   torch.zeros(2, dtype=torch.bool)))
        learner.update(draws)
        del i


@pytest.mark.parametrize("opts", [{}, {"n_step": 3, "beta": 0.5, "actor_rule": "cacla", "optimizer": "sgd"},
                                  {"target_update": "hard", "target_period": 20, "multipass": False, "loss": "huber"},
                                  {"actor_search": 4}, {"actor_search": 3, "multipass": False},
                                  {"twin_q": True, "actor_search": 3, "search_sigma": 0.3},
                                  {"target_noise": 0.2, "actor_search": 3, "search_weight": 2.0}])
def test_runs_are_independent_bitwise(opts):
    """Changing run 1's data leaves run 0's weights, optimiser moments and targets bit for bit the same."""
    a = _learner(2, gamma=0.9, learning_starts=32, **opts)
    b = _learner(2, gamma=0.9, learning_starts=32, **opts)
    _feed(a, 0, change_run1=False)
    _feed(b, 0, change_run1=True)
    assert a.updates == b.updates > 100
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        shared = name.startswith(("explorer.low", "explorer.high"))  # [W] bounds, not per run
        if not isinstance(pa, torch.Tensor) or pa.ndim == 0 or pa.shape[0] != 2 or shared:
            continue
        assert torch.equal(pa[0], pb[0]), name
    moved = [n for (n, pa), pb in zip(a.state_dict().items(), b.state_dict().values())
             if n.startswith("q.") and not torch.equal(pa[1], pb[1])]
    assert moved  # run 1 did learn something else
    for group in ("q_optimizer", "actor_optimizer"):
        sa, sb = getattr(a, group).state_dict()["state"], getattr(b, group).state_dict()["state"]
        for key in sa:
            for moment in ("exp_avg", "exp_avg_sq", "momentum_buffer"):
                if moment in sa[key] and sa[key][moment] is not None:
                    assert torch.equal(sa[key][moment][0], sb[key][moment][0])


def test_no_update_before_learning_starts_and_stats_after():
    learner = _learner(1, learning_starts=50)
    gen = torch.Generator().manual_seed(0)
    for i in range(49):
        act = learner.act(torch.ones(1, 2), gen)
        learner.observe(Experience(torch.ones(1, 2), act.action, act.param, torch.ones(1), torch.ones(1, 2),
                                   torch.ones(1, dtype=torch.bool), torch.zeros(1, dtype=torch.bool)))
        assert learner.update(gen) == {}, i
    learner.observe(Experience(torch.ones(1, 2), act.action, act.param, torch.ones(1), torch.ones(1, 2),
                               torch.ones(1, dtype=torch.bool), torch.zeros(1, dtype=torch.bool)))
    stats = learner.update(gen)
    assert set(stats) == {"q_loss", "q_grad_norm", "actor_grad_norm"} and stats["q_loss"].shape == (1,)


def test_initial_params_set_the_greedy_parameters():
    learner = _learner(2)
    learner.set_initial_params(torch.tensor([-0.8, -0.97, 0.86]))
    act = learner.act(torch.ones(2, 2), explore=False)
    expect = torch.tensor([-0.8, -0.97, 0.86])[act.action]
    torch.testing.assert_close(act.param[:, 0], expect, atol=0.01, rtol=0)


def test_observations_are_scaled_to_minus_one_one():
    learner = _learner(1, obs_low=torch.zeros(2), obs_high=torch.tensor([1.0, 4.0]))
    assert learner.scale_obs(torch.tensor([[0.0, 4.0]])).tolist() == [[-1.0, 1.0]]
    assert learner.scale_obs(torch.tensor([[0.5, 1.0]])).tolist() == [[0.0, -0.5]]


def test_config_errors_name_the_key():
    space = ParamActionSpace.uniform(3, 1, -1.0, 1.0)
    with pytest.raises(ConfigError, match="actor_rule must be one of \\['pdqn', 'cacla'\\], got 'sgd'"):
        PDQNLearner(1, 2, space, actor_rule="sgd")
    with pytest.raises(ConfigError, match="lr_q must be .*, got 0"):
        PDQNLearner(1, 2, space, lr_q=0)
    with pytest.raises(ConfigError, match="param_sizes must give 3 sizes"):
        PDQNLearner(1, 2, space, param_sizes=[1, 1])
    with pytest.raises(ConfigError, match="beta must be .*, got 2"):
        PDQNLearner(1, 2, space, beta=2)
    with pytest.raises(ConfigError, match="actor_search must be .*, got -1"):
        PDQNLearner(1, 2, space, actor_search=-1)
    with pytest.raises(ConfigError, match="search_sigma must be .*, got 0"):
        PDQNLearner(1, 2, space, actor_search=4, search_sigma=0)
    with pytest.raises(ConfigError, match="search_weight must be .*, got -1"):
        PDQNLearner(1, 2, space, actor_search=4, search_weight=-1)
    with pytest.raises(ConfigError, match="target_noise must be .*, got -0.1"):
        PDQNLearner(1, 2, space, target_noise=-0.1)
    with pytest.raises(ConfigError, match="target_noise_clip must be .*, got 0"):
        PDQNLearner(1, 2, space, target_noise=0.2, target_noise_clip=0)
    with pytest.raises(ConfigError, match=r"value_bounds must be a list \[low, high\] of two numbers, got \[1.0\]"):
        PDQNLearner(1, 2, space, value_bounds=[1.0])
    with pytest.raises(ConfigError, match=r"value_bounds must have low < high, got \[1.0, 0.0\]"):
        PDQNLearner(1, 2, space, value_bounds=[1.0, 0.0])
    with pytest.raises(ConfigError, match="value_bounds\\[1\\] must be a finite number, got inf"):
        PDQNLearner(1, 2, space, value_bounds=[0.0, float("inf")])
    with pytest.raises(ConfigError, match="twin_q must be true or false, got 'yes'"):
        PDQNLearner(1, 2, space, twin_q="yes")


def test_resume_from_state_dict_continues_identically():
    """Weights, targets, replay, explorer, optimiser moments and the update count travel in ``state_dict``."""
    a = _learner(2, gamma=0.9)
    env = PeakTask(2)
    _train(a, env, 120, seed=3)
    b = _learner(2, gamma=0.9)
    b.load_state_dict(copy.deepcopy(a.state_dict()))
    assert b.updates == a.updates and len(b.replay) == len(a.replay)
    _train(a, env, 40, seed=4)
    _train(b, env, 40, seed=4)
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        if isinstance(pa, torch.Tensor):
            assert torch.equal(pa, pb), name


def test_twin_q_bootstraps_from_the_smaller_target_value_of_each_action():
    """``max_k min(Q1'(s', k, x'), Q2'(s', k, x'))``, restated from the two target heads."""
    learner = _learner(2, twin_q=True)
    assert learner.q2 is not None and learner.q2_target is not None
    obs = torch.randn(2, 16, 2, generator=torch.Generator().manual_seed(1))
    x = learner.actor_target(obs)
    q1, q2 = learner.q_values(learner.q_target, obs, x), learner.q_values(learner.q2_target, obs, x)
    want = torch.minimum(q1, q2).amax(-1)
    torch.testing.assert_close(learner.next_values(obs), want)
    assert bool((want < q1.amax(-1)).any())  # the second head does lower some targets
    single = _learner(2)
    torch.testing.assert_close(single.next_values(obs), q1.amax(-1))  # the same first heads without it


def test_target_noise_values_the_target_at_clipped_noisy_parameters():
    """``max_k Q'(s', k, clip(x' + clip(s N, -c, c)))``, restated with the same draws; none without it."""
    learner = _learner(2, target_noise=0.4, target_noise_clip=0.3)
    obs = torch.randn(2, 16, 2, generator=torch.Generator().manual_seed(1))
    x = learner.actor_target(obs)
    noise = (0.4 * torch.randn(x.shape, generator=torch.Generator().manual_seed(2))).clamp(-0.3, 0.3)
    assert bool((noise.abs() == 0.3).any()) and bool((noise.abs() < 0.3).any())  # the noise clip is exercised
    moved = (x + noise).clamp(-1.0, 1.0)
    want = learner.q_values(learner.q_target, obs, moved).amax(-1)
    torch.testing.assert_close(learner.next_values(obs, torch.Generator().manual_seed(2)), want)
    plain = learner.q_values(learner.q_target, obs, x).amax(-1)
    assert not torch.allclose(want, plain)
    torch.testing.assert_close(_learner(2).next_values(obs, torch.Generator().manual_seed(2)), plain)


def test_target_noise_schedule_moves_the_width_linearly_then_holds():
    """``target_noise_final``: 0.4 -> 0.1 over 100 updates: 0.25 at 50, 0.1 from 100 on, used in the targets."""
    learner = _learner(2, target_noise=0.4, target_noise_final=0.1, target_noise_updates=100)
    widths = {}
    for updates in (0, 50, 100, 250):
        learner.updates = updates
        widths[updates] = learner.current_target_noise()
    assert widths == pytest.approx({0: 0.4, 50: 0.25, 100: 0.1, 250: 0.1})
    learner.updates = 50
    obs = torch.randn(2, 16, 2, generator=torch.Generator().manual_seed(1))
    x = learner.actor_target(obs)
    noise = (0.25 * torch.randn(x.shape, generator=torch.Generator().manual_seed(2))).clamp(-0.5, 0.5)
    want = learner.q_values(learner.q_target, obs, (x + noise).clamp(-1.0, 1.0)).amax(-1)
    torch.testing.assert_close(learner.next_values(obs, torch.Generator().manual_seed(2)), want)
    to_zero = _learner(2, target_noise=0.4, target_noise_final=0.0, target_noise_updates=10)
    to_zero.updates = 10  # no smoothing left: the plain target, and no draw taken
    gen = torch.Generator().manual_seed(2)
    plain = to_zero.q_values(to_zero.q_target, obs, to_zero.actor_target(obs)).amax(-1)
    torch.testing.assert_close(to_zero.next_values(obs, gen), plain)
    assert torch.equal(gen.get_state(), torch.Generator().manual_seed(2).get_state())
    assert _learner(2, target_noise=0.4).current_target_noise() == 0.4  # no schedule: constant


def test_learning_rate_schedule_moves_both_rates_linearly_then_holds():
    """``lr_final_factor`` 0.25 from update 10 over 20: factor 1 until 10, 0.625 at 20, 0.25 from 30 on."""
    learner = _learner(2, lr_final_factor=0.25, lr_decay_start=10, lr_decay_updates=20)
    factors = {}
    for updates in (0, 10, 20, 30, 100):
        learner.updates = updates
        factors[updates] = learner.current_lr_factor()
    assert factors == pytest.approx({0: 1.0, 10: 1.0, 20: 0.625, 30: 0.25, 100: 0.25})
    assert _learner(2).current_lr_factor() == 1.0
    learner.updates = 20  # a checkpoint carries the update count, so a resumed run continues the schedule
    resumed = _learner(2, lr_final_factor=0.25, lr_decay_start=10, lr_decay_updates=20)
    resumed.load_state_dict(learner.state_dict())
    assert resumed.current_lr_factor() == pytest.approx(0.625)


def test_learning_rate_schedule_sets_the_rate_each_update_uses():
    """After 29 updates (factor 0.325 at the 29th), the next one steps at 0.2875 x the rates: the same weights
    as a fixed-rate copy set to those rates by hand (SGD: a step is rate x gradient)."""
    scheduled = _learner(2, optimizer="sgd", lr_final_factor=0.25, lr_decay_start=10, lr_decay_updates=20)
    _train(scheduled, PeakTask(2), 60)  # updates from the 32nd transition on: 29 of them
    assert scheduled.updates == 29
    assert scheduled.q_optimizer.param_groups[0]["lr"] == pytest.approx(3e-3 * 0.325)
    assert scheduled.actor_optimizer.param_groups[0]["lr"] == pytest.approx(3e-3 * 0.325)
    by_hand = copy.deepcopy(scheduled)
    by_hand.lr_final_factor = None
    for optimizer in (by_hand.q_optimizer, by_hand.actor_optimizer):
        optimizer.param_groups[0]["lr"] = 3e-3 * 0.2875
    stale = copy.deepcopy(by_hand)  # the rate left where it was moves the weights elsewhere: the check can fail
    for optimizer in (stale.q_optimizer, stale.actor_optimizer):
        optimizer.param_groups[0]["lr"] = 3e-3 * 0.325
    for learner in (scheduled, by_hand, stale):
        learner.update(torch.Generator().manual_seed(5))
    for mine, theirs in zip(scheduled.parameters(), by_hand.parameters()):
        torch.testing.assert_close(mine, theirs, rtol=0, atol=1e-7)
    assert max((mine - theirs).abs().max().item() for mine, theirs in zip(scheduled.parameters(),
                                                                        stale.parameters())) > 1e-6
    fixed = _learner(2, optimizer="sgd")
    _train(fixed, PeakTask(2), 60)
    assert fixed.q_optimizer.param_groups[0]["lr"] == 3e-3  # no schedule: the rates are never touched


def test_learning_rate_schedule_needs_a_length_and_a_factor_at_least_zero():
    space = ParamActionSpace.uniform(2, 1, -1.0, 1.0)
    with pytest.raises(ConfigError, match="lr_decay_updates: expected a positive number .*, got 0"):
        PDQNLearner(1, 2, space, lr_final_factor=0.1)
    with pytest.raises(ConfigError, match="lr_final_factor must be .*, got -0.5"):
        PDQNLearner(1, 2, space, lr_final_factor=-0.5, lr_decay_updates=10)
    with pytest.raises(ConfigError, match="lr_decay_start must be .*, got -1"):
        PDQNLearner(1, 2, space, lr_final_factor=0.1, lr_decay_start=-1, lr_decay_updates=10)


def test_target_noise_schedule_needs_a_length():
    space = ParamActionSpace.uniform(2, 1, -1.0, 1.0)
    with pytest.raises(ConfigError, match="target_noise_updates: expected a positive number .*, got 0"):
        PDQNLearner(1, 2, space, target_noise=0.2, target_noise_final=0.05)
    with pytest.raises(ConfigError, match=r"starts from target_noise, which is 0; expected null .*got 0.05"):
        PDQNLearner(1, 2, space, target_noise=0.0, target_noise_final=0.05, target_noise_updates=10)
    with pytest.raises(ConfigError, match="target_noise_final must be .*, got -0.1"):
        PDQNLearner(1, 2, space, target_noise=0.2, target_noise_final=-0.1, target_noise_updates=10)


def test_value_bounds_clamp_the_bootstrapped_value_and_nothing_else():
    """``clamp(max_k Q'(s', k, x'), low, high)``: values outside are moved to the bound, those inside stay."""
    plain = _learner(2)
    obs = torch.randn(2, 64, 2, generator=torch.Generator().manual_seed(1))
    free = plain.next_values(obs)
    low, high = float(free.quantile(0.25)), float(free.quantile(0.75))
    bounded = _learner(2, value_bounds=[low, high])
    got = bounded.next_values(obs)
    torch.testing.assert_close(got, free.clamp(low, high))
    assert bool((got == low).any()) and bool((got == high).any())  # both bounds are exercised
    inside = (free > low) & (free < high)
    assert bool(inside.any()) and torch.equal(got[inside], free[inside])


def test_value_bounds_keep_a_diverging_head_out_of_its_targets():
    """A target head that rates every state at 5 (no return can exceed 1) bootstraps from 1 with bounds [-1, 1]."""
    learner = _learner(1, gamma=0.9, value_bounds=[-1.0, 1.0])
    with torch.no_grad():
        for p_ in learner.q_target.parameters():
            p_.zero_()
        learner.q_target.out.bias.fill_(5.0)  # Q' = 5 everywhere
    obs = torch.randn(1, 8, 2, generator=torch.Generator().manual_seed(0))
    values = learner.next_values(obs)
    assert torch.equal(values, torch.ones_like(values))  # clamped to the upper bound, not below it
    unbounded = _learner(1, gamma=0.9)
    unbounded.q_target.load_state_dict(learner.q_target.state_dict())
    assert bool((unbounded.next_values(obs) > 1.0).all())


def test_twin_q_search_follows_a_draw_only_where_both_heads_rate_it_higher():
    """The search ranks draws by the smaller head: a draw that only one head likes is not followed."""
    space = ParamActionSpace(torch.tensor([[-1.0], [-1.0]]), torch.tensor([[1.0], [1.0]]), sizes=[1, 1])
    learner = PDQNLearner(1, 3, space, param_sizes=[1, 1], actor_search=32, twin_q=True)
    fooled = lambda p: -0.1 * (p - 0.8) ** 2  # noqa: E731  head 1 likes 0.8 for both actions, little else
    honest = lambda p: -(p + 0.5) ** 2 - 10 * (p > 0).float()  # noqa: E731  head 2 does not
    learner.candidate_values = lambda net, obs, params: (fooled if net is learner.q else honest)(params)
    x = torch.zeros(1, 4, 2)
    got = learner.search_direction(torch.zeros(1, 4, 3), x, torch.Generator().manual_seed(0))
    assert bool((got < 0).all())  # every slot moves toward negative parameters, not toward 0.8
    learner.q2 = None  # the first head alone follows the fooled peak
    got = learner.search_direction(torch.zeros(1, 4, 3), x, torch.Generator().manual_seed(0))
    assert bool((got > 0).all())


def test_twin_q_resumes_from_state_dict_identically():
    """The second head, its target and its optimiser travel in ``state_dict``."""
    a = _learner(2, gamma=0.9, twin_q=True)
    env = PeakTask(2)
    _train(a, env, 120, seed=3)
    b = _learner(2, gamma=0.9, twin_q=True)
    b.load_state_dict(copy.deepcopy(a.state_dict()))
    assert b.q2_optimizer is not None and b.q2_optimizer.state_dict()["state"]
    _train(a, env, 40, seed=4)
    _train(b, env, 40, seed=4)
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        if isinstance(pa, torch.Tensor):
            assert torch.equal(pa, pb), name
    assert any(name.startswith("q2.") for name in a.state_dict())


def test_twin_q_learns_the_task():
    learner = _learner(2, twin_q=True)
    _train(learner, PeakTask(2), 400)
    returns = evaluate_greedy(learner, PeakTask(2), 5)
    assert bool((returns > 0.97).all())


def test_shared_mode_is_one_learner_fed_by_every_copy():
    """R environment copies, one set of weights: it learns the task from all their transitions."""
    learner = _learner(4, shared=True, batch_size=32)
    assert learner.q.state_in.weight.shape[0] == 1 and learner.actor.out.weight.shape[0] == 1
    assert learner.replay.obs.shape[0] == 4  # a stream per copy
    _train(learner, PeakTask(4), 400)
    assert learner.updates > 350
    act = learner.act(torch.ones(4, 2), explore=False)
    assert act.action.tolist() == [1, 1, 1, 1] and (act.param[:, 0] - 0.5).abs().max() < 0.15
    assert learner.stats["q_loss"].shape == (4,)


def test_shared_mode_pools_every_streams_share_into_one_minibatch():
    learner = _learner(4, shared=True, batch_size=10, learning_starts=10)
    seen = []
    learner.replay.sample = lambda n, g=None, _sample=learner.replay.sample: seen.append(n) or _sample(n, g)
    fitted = []
    learner._fit_q = lambda net, opt, b, target, _fit=learner._fit_q: fitted.append(b.obs.shape) or _fit(net, opt, b,
                                                                                                       target)
    _feed_peak = PeakTask(4)
    _train(learner, _feed_peak, 12)
    assert set(seen) == {3}  # ceil(10 / 4) per stream: a minibatch of 12
    assert fitted and set(fitted) == {(1, 12, 2)}  # the one learner fits all four streams' shares at once
    with pytest.raises(ConfigError, match="shared must be true or false, got 1"):
        _learner(2, shared=1)


def test_importance_weights_scale_each_transitions_squared_error_in_the_q_loss():
    learner = _learner(2, prioritized=True)
    _train(learner, PeakTask(2), 40)
    b = learner.replay.sample(8, torch.Generator().manual_seed(3))
    weight = torch.tensor([[1.0, 0.0] * 4, [0.5, 1.0] * 4])
    b = b._replace(weight=weight)
    target = torch.linspace(-1, 1, 16).reshape(2, 8)
    q_before = learner.q.chosen(b.obs, b.params, b.action).detach()
    per_run, q_sa, _ = learner._fit_q(learner.q, learner.q_optimizer, b, target)
    torch.testing.assert_close(q_sa, q_before)
    torch.testing.assert_close(per_run, (weight * (q_before - target) ** 2).mean(1))
    assert not torch.allclose(per_run, ((q_before - target) ** 2).mean(1))  # the weights change it


def test_prioritized_replay_learns_the_task_and_keeps_priorities_per_run():
    learner = _learner(2, prioritized=True)
    _train(learner, PeakTask(2), 400)
    act = learner.act(torch.ones(2, 2), explore=False)
    assert act.action.tolist() == [1, 1] and (act.param[:, 0] - 0.5).abs().max() < 0.15
    held = learner.replay.priority[:, :len(learner.replay)]
    assert held.shape == (2, 400) and not torch.equal(held[0], held[1]) and bool((held > 0).all())
