"""The meta-learning explorer: hand-computed first steps, scripted rewards, run axis, buffers, config."""

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchparam.config import build, register_configs
from torchparam.explore import MetaExplorer
from torchparam.explore.base import Transition, fill_missing_buffers
from torchparam.spaces import ParamAction, ParamActionSpace

CONF = str(Path(__file__).resolve().parents[1] / "conf")
ONE = torch.ones(1, 1)


def feed(ex, rewards, terminated=None, truncated=None):
    """Observe one reward per run (a [R] tensor or a list for R = 1), with episode ends where given."""
    r = torch.as_tensor(rewards, dtype=torch.float32).reshape(-1)
    runs = r.shape[0]
    obs, no = torch.ones(runs, 1), torch.zeros(runs, dtype=torch.bool)
    action = ParamAction(torch.zeros(runs, dtype=torch.long), torch.zeros(runs, 1))
    ends = [no if e is None else torch.as_tensor(e) for e in (terminated, truncated)]
    ex.observe(Transition(obs, action, r, obs, *ends))


def code_g(m, g):
    """The authors' code: 20 / (1 + 19 exp(g m)), floored at 0.1."""
    return max(0.1, 20.0 / (1.0 + 19.0 * math.exp(g * m)))


def make(**kw):
    args = dict(tau1=2.0, tau2=4.0, mu=0.5, b0=2.0, g=3.0, sigma_max=20.0, sigma_zero=1.0)
    args.update(kw)
    return MetaExplorer(runs=1, num_actions=3, num_params=1, **args)


# rewards 1, 2, 0.5 with tau1 = 2, tau2 = 4, mu = 0.5 (all dyadic, so float32 is exact):
#   r_bar  = 0.5, 1.25, 0.875
#   r_bbar = 0.125, 0.40625, 0.5234375            (filtering r_bar)
#   mu (r_bar - r_bbar) = 0.1875, 0.421875, 0.17578125
#   r_l    = 0.25, 0.6875, 0.640625               (filtering r)
#   mu (r_bar - r_l) = 0.125, 0.28125, 0.1171875
HAND = {
    ("integrated", "r_bar"): ([0.5, 1.25, 0.875], [0.125, 0.40625, 0.5234375], [0.1875, 0.609375, 0.78515625]),
    ("direct", "r_bar"): ([0.5, 1.25, 0.875], [0.125, 0.40625, 0.5234375], [0.1875, 0.421875, 0.17578125]),
    ("integrated", "r"): ([0.5, 1.25, 0.875], [0.25, 0.6875, 0.640625], [0.125, 0.40625, 0.5234375]),
    ("direct", "r"): ([0.5, 1.25, 0.875], [0.25, 0.6875, 0.640625], [0.125, 0.28125, 0.1171875]),
}


@pytest.mark.parametrize("reading,long_average", sorted(HAND))
def test_meta_first_steps_equal_hand_computed_values(reading, long_average):
    ex = make(reading=reading, long_average=long_average)
    exp = ex(ONE, torch.zeros(1, 3))
    assert exp.beta.item() == 2.0 and exp.sigma[0, 0, 0].item() == pytest.approx(1.0)  # F(0) = b0, G(0) = 1
    short, long, m = HAND[reading, long_average]
    for t, r in enumerate([1.0, 2.0, 0.5]):
        feed(ex, [r])
        assert ex.r_short.item() == short[t] and ex.r_long.item() == long[t] and ex.m.item() == m[t]
        exp = ex(ONE, torch.tensor([[0.0, 1.0, 2.0]]))
        assert exp.beta.item() == pytest.approx(m[t] + 2.0, abs=1e-6)
        assert exp.sigma[0, :, 0].tolist() == pytest.approx([code_g(m[t], 3.0)] * 3, rel=1e-5)
        assert exp.logits[0].tolist() == pytest.approx([0.0, m[t] + 2.0, 2 * (m[t] + 2.0)], rel=1e-6)
    stats = ex.stats()
    assert set(stats) == {"meta/r_short", "meta/r_long", "meta/m"}
    assert stats["meta/m"].tolist() == [m[-1]] and stats["meta/r_long"].tolist() == [long[-1]]


def test_meta_beta_is_floored_at_zero_and_has_a_slope():
    ex = make(reading="direct", b0=-0.1, slope=2.0)
    feed(ex, [1.0])  # m = 0.1875
    assert ex(ONE, torch.zeros(1, 3)).beta.item() == pytest.approx(2 * 0.1875 - 0.1)
    feed(ex, [0.0])  # r_bar 0.25, r_bbar 0.15625: m = 0.046875, 2 m - 0.1 < 0
    assert ex(ONE, torch.zeros(1, 3)).beta.item() == 0.0


def test_meta_sigma_has_ceiling_g0_and_floor():
    ex = make(reading="direct", sigma_max=20.0, sigma_zero=19.8, g=3.0)
    assert ex.sigma_now().item() == pytest.approx(19.8)
    for m, want in ((-100.0, 20.0), (100.0, 0.1), (1.0, 20.0 / (1.0 + (20.0 / 19.8 - 1.0) * math.exp(3.0)))):
        ex.m.fill_(m)
        assert ex.sigma_now().item() == pytest.approx(want, rel=1e-5)


def scripted_rewards():
    """Steady engagement 10, a switch (E decays 5% per step for 150 steps), then recovery to 10 (paper reward)."""
    e, out = 10.0, []
    for phase, n in (("steady", 600), ("drop", 150), ("recover", 600)):
        for _ in range(n):
            new = e if phase == "steady" else e * 0.95 if phase == "drop" else e + 0.1 * (10.0 - e)
            out.append(0.3 * new + 0.7 * (new - e))  # the paper's reward
            e = new
    return out


@pytest.mark.parametrize("reading", ["integrated", "direct"])
def test_meta_sigma_rises_and_beta_falls_after_reward_drop_then_both_return(reading):
    kw = dict(tau1=3.0, tau2=10.0, mu=0.2, b0=5.0, g=3.0, sigma_zero=19.8) if reading == "integrated" else \
        dict(tau1=1.0, tau2=50.0, mu=1.0, b0=10.0, g=100.0, sigma_zero=10.0)
    ex = MetaExplorer(1, 6, 1, reading=reading, **kw)
    beta, sigma = [], []
    for r in scripted_rewards():
        feed(ex, [r])
        beta.append(ex.beta_now().item())
        sigma.append(ex.sigma_now().item())
    steady_b, steady_s = beta[599], sigma[599]
    assert max(sigma[600:750]) > 1.5 * steady_s + 1.0 and min(beta[600:750]) < steady_b - 1.0
    assert beta[-1] == pytest.approx(steady_b, abs=0.05) and sigma[-1] == pytest.approx(steady_s, abs=0.05)
    if reading == "integrated":  # the level reading: exploit at E = 10, explore once engagement collapsed
        assert steady_s < 0.2 and sigma[749] > 19.0 and beta[749] < 5.1
    else:  # the change reading: exploit while reward improves
        assert min(sigma[750:]) < 0.5 * steady_s


def test_meta_batched_runs_equal_a_loop_of_single_runs():
    settings = [dict(reading="integrated", tau1=3.0, mu=0.2), dict(reading="direct", tau2=7.0, g=10.0),
                dict(reading="integrated", long_average="r", b0=1.0, sigma_zero=5.0),
                dict(reading="direct", long_average="r", slope=0.5, mu=2.0)]
    torch.manual_seed(0)
    rewards = torch.rand(40, len(settings)) * 3.0
    q = torch.randn(len(settings), 6)
    singles = [MetaExplorer(1, 6, 1, **s) for s in settings]
    batched = MetaExplorer(len(settings), 6, 1)
    for key in ("tau1", "tau2", "mu", "b0", "slope", "g", "sigma_max", "sigma_zero"):
        getattr(batched, key).copy_(torch.cat([getattr(s, key) for s in singles]))
    batched.integrated.copy_(torch.cat([s.integrated for s in singles]))
    batched.filter_r.copy_(torch.cat([s.filter_r for s in singles]))
    for r in rewards:
        feed(batched, r)
        for i, s in enumerate(singles):
            feed(s, r[i:i + 1])
    exp = batched(torch.ones(4, 1), q)
    for i, s in enumerate(singles):
        one = s(ONE, q[i:i + 1])
        assert torch.equal(batched.m[i:i + 1], s.m) and torch.equal(batched.r_long[i:i + 1], s.r_long)
        assert torch.equal(exp.logits[i:i + 1], one.logits) and torch.equal(exp.sigma[i:i + 1], one.sigma)


def test_meta_episode_signal_reads_each_return_once_at_the_episode_end():
    # run 0 reads episodes, run 1 every step; the episodes of run 0: 1 + 2 + (-1) = 2 (terminated), then 4 + 2 = 6
    ex = MetaExplorer(2, 3, 1, reading="direct", tau1=2.0, tau2=4.0, mu=0.5, signal="episode")
    ex.episodic[1] = False
    steps = [([1.0, 1.0], [False, False]), ([2.0, 2.0], [False, False]), ([-1.0, -1.0], [True, False]),
             ([4.0, 0.5], [False, True]), ([2.0, 0.0], [False, False])]
    for t, (r, done) in enumerate(steps[:2]):
        feed(ex, r, done)
        assert ex.m[0].item() == 0.0 and ex.r_short[0].item() == 0.0  # nothing read before the end
        assert ex.episode_return[0].item() == sum(s[0][0] for s in steps[:t + 1])
    feed(ex, *steps[2])
    # the return 2 read once: r_bar = 2/2 = 1, r_bbar = 1/4, m = 0.5 (1 - 1/4) = 0.375
    assert (ex.r_short[0].item(), ex.r_long[0].item(), ex.m[0].item()) == (1.0, 0.25, 0.375)
    assert ex.episode_return[0].item() == 0.0  # the next episode starts from 0
    # run 1 read every step: rewards 1, 2, -1 as in the step reading (a truncation is an end too, below)
    step = make(reading="direct")
    for r in (1.0, 2.0, -1.0):
        feed(step, [r])
    assert torch.equal(ex.m[1:], step.m) and torch.equal(ex.r_long[1:], step.r_long)
    feed(ex, *steps[3])
    feed(ex, *steps[4])
    assert (ex.r_short[0].item(), ex.m[0].item(), ex.episode_return[0].item()) == (1.0, 0.375, 6.0)
    assert ex.episode_return[1].item() == 0.0  # a step-reading run keeps no return


def test_meta_episode_signal_counts_a_truncation_as_an_end():
    ex = MetaExplorer(1, 3, 1, reading="direct", tau1=2.0, tau2=4.0, mu=0.5, signal="episode")
    feed(ex, [3.0])
    feed(ex, [1.0], truncated=[True])
    assert (ex.r_short.item(), ex.episode_return.item()) == (2.0, 0.0)  # the return 4 read: 4 / 2


def test_meta_checkpoint_without_the_signal_buffers_loads_as_the_step_reading():
    old = MetaExplorer(2, 6, 1)
    feed(old, [1.0, 2.0])
    state = {k: v for k, v in old.state_dict().items() if k not in ("episodic", "episode_return")}
    new = MetaExplorer(2, 6, 1, signal="episode")
    new.load_state_dict(state)
    assert not bool(new.episodic.any()) and torch.equal(new.m, old.m)


def test_meta_state_lives_in_buffers_and_moves_with_to():
    ex = MetaExplorer(2, 6, 1, noise=0.5)
    names = set(ex.state_dict())
    assert {"tau1", "tau2", "mu", "b0", "slope", "g", "sigma_max", "sigma_zero", "noise", "noise_hold",
            "integrated", "filter_r", "r_short", "r_long", "m", "perturbation", "noise_age", "steps"} <= names
    for r in ([1.0, 2.0], [0.5, 0.0]):
        feed(ex, r)
    copy = MetaExplorer(2, 6, 1, noise=0.5)
    copy.load_state_dict(ex.state_dict())
    assert torch.equal(copy.m, ex.m) and torch.equal(copy.r_long, ex.r_long)
    ex64 = ex.to(torch.float64)
    assert ex64.m.dtype == torch.float64 and ex64.steps.dtype == torch.long and ex64.integrated.dtype == torch.bool
    ex64.observe(Transition(torch.ones(2, 1, dtype=torch.float64),
                            ParamAction(torch.zeros(2, dtype=torch.long), torch.zeros(2, 1, dtype=torch.float64)),
                            torch.tensor([1.0, 1.0], dtype=torch.float64), torch.ones(2, 1, dtype=torch.float64),
                            torch.zeros(2, dtype=torch.bool), torch.zeros(2, dtype=torch.bool)))
    exp = ex64(torch.ones(2, 1, dtype=torch.float64), torch.zeros(2, 6, dtype=torch.float64))
    assert exp.sigma.dtype == torch.float64 and exp.logits.dtype == torch.float64


def test_meta_noise_is_held_and_learned_schweighofer_doya():
    space = ParamActionSpace.uniform(6, 1, -100, 100)
    ex = MetaExplorer(3, 6, 1, reading="integrated", noise=2.0, noise_hold=5, tau1=2.0, tau2=4.0, mu=0.5)
    gen = torch.Generator().manual_seed(1)
    obs, q, theta = torch.ones(3, 1), torch.zeros(3, 6), torch.zeros(3, 6, 1)
    seen = []
    for _ in range(12):
        ex.act(obs, q, theta, space, gen)
        seen.append(ex.perturbation.clone())
        m_before, n = ex.m.clone(), ex.perturbation.clone()
        r_short, r_long = ex.r_short.clone(), ex.r_long.clone()
        feed(ex, [1.0, 0.0, 2.0])
        new_short = r_short + (torch.tensor([1.0, 0.0, 2.0]) - r_short) / 2
        new_long = r_long + (new_short - r_long) / 4
        assert torch.allclose(ex.m, m_before + 0.5 * (new_short - new_long) * n)  # m += mu (r_bar - r_bbar) n
    assert all(torch.equal(seen[0], s) for s in seen[:5]) and all(torch.equal(seen[5], s) for s in seen[5:10])
    assert not torch.equal(seen[0], seen[5]) and not torch.equal(seen[5], seen[10])
    assert seen[0].abs().min() > 0
    assert "meta/noise" in ex.stats()
    beta = ex(obs, q).beta
    assert torch.allclose(beta, (ex.m + ex.perturbation + ex.b0).clamp(min=0))


def test_meta_without_noise_draws_nothing():
    space = ParamActionSpace.uniform(6, 1, -100, 100)
    a, b = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    ex = MetaExplorer(2, 6, 1)
    ex.act(torch.ones(2, 1), torch.zeros(2, 6), torch.zeros(2, 6, 1), space, a)
    from torchparam.explore import FixedExplorer
    fixed = FixedExplorer(2, 6, 1, beta=5.0, sigma=19.8)
    fixed.act(torch.ones(2, 1), torch.zeros(2, 6), torch.zeros(2, 6, 1), space, b)
    assert torch.equal(a.get_state(), b.get_state())


@pytest.mark.parametrize("key,value,match", [
    ("tau1", 0.0, "explorer.tau1 must be a finite number >= 1, got 0.0"), ("tau2", -1.0, "explorer.tau2"),
    # r += (x - r) / 0.3 diverged: a numerical stop at step 104 instead of a config error
    ("tau1", 0.3, "explorer.tau1 must be a finite number >= 1, got 0.3"),
    ("mu", -0.1, "explorer.mu"),
    ("g", float("nan"), "explorer.g"), ("sigma_zero", 25.0, "explorer.sigma_zero"), ("noise", -1.0, "explorer.noise"),
    ("noise_hold", 0, "explorer.noise_hold"), ("reading", "both", "explorer.reading"),
    ("long_average", "rr", "explorer.long_average"), ("clamp", float("nan"), "explorer.clamp"),
    ("signal", "episodes", "explorer.signal"), ("choice", "greedy", "explorer.choice"),
    ("epsilon_initial", 1.5, "explorer.epsilon_initial"), ("epsilon_final", -0.1, "explorer.epsilon_final"),
    ("epsilon_episodes", -1, "explorer.epsilon_episodes"), ("random_params", True, "explorer.choice=epsilon"),
])
def test_meta_bad_values_name_the_key(key, value, match):
    with pytest.raises(ValueError, match=match):
        MetaExplorer(1, 6, 1, **{key: value})


def test_meta_config_builds_an_explorer_that_reads_integrated_rewards():
    """The schema against the constructor and the YAML file: tests/test_config_schemas.py."""
    register_configs()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=["explorer=meta"])
    ex = build(cfg.explorer, runs=2, num_actions=6, num_params=1)
    assert isinstance(ex, MetaExplorer) and bool(ex.integrated.all()) and not bool(ex.episodic.any())
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=["explorer=meta", "explorer.signal=episode"])
    assert bool(build(cfg.explorer, runs=2, num_actions=6, num_params=1).episodic.all())


# ---- choice=epsilon: MP-DQN's epsilon-greedy choice, the parameters at the meta-learned sigma


def test_meta_epsilon_choice_anneals_per_episode_and_draws_at_the_meta_sigma():
    """Draw for draw against a restatement: explore-or-not, the random action, the Gaussian at G(m)."""
    space = ParamActionSpace.uniform(3, 1, -1.0, 1.0)
    ex = MetaExplorer(4, 3, 1, choice="epsilon", epsilon_initial=1.0, epsilon_final=0.2, epsilon_episodes=4,
                      reading="direct", tau1=2.0, tau2=4.0, mu=0.5, sigma_max=0.5, sigma_zero=0.3, g=3.0)
    q = torch.tensor([[0.0, 1.0, 0.5]] * 4)
    theta = torch.tensor([[[0.1], [0.2], [0.3]]] * 4)
    obs = torch.ones(4, 1)
    for episode in range(6):
        eps = 1.0 + (0.2 - 1.0) * min(episode / 4, 1.0)  # linear in the episodes done, then flat
        assert torch.allclose(ex.epsilon_now(), torch.full((4,), eps))
        probs = ex(obs, q).logits.exp()
        assert torch.allclose(probs, torch.tensor([[eps / 3, 1 - 2 * eps / 3, eps / 3]] * 4))
        gen, mine = torch.Generator().manual_seed(episode), torch.Generator().manual_seed(episode)
        d = ex.act(obs, q, theta, space, gen)
        explore = torch.rand(4, generator=mine) < eps
        random_action = torch.randint(0, 3, (4,), generator=mine)
        action = torch.where(explore, random_action, torch.ones(4, dtype=torch.long))
        # G(m) = sigma_max / (1 + (sigma_max / sigma_zero - 1) exp(g m)), floored at 0.1, by hand
        sigma = (0.5 / (1 + (0.5 / 0.3 - 1) * torch.exp(3.0 * ex.m))).clamp(min=0.1)
        center = theta[torch.arange(4), action]
        param = (center + sigma[:, None] * torch.randn(4, 1, generator=mine)).clamp(-1.0, 1.0)
        assert torch.equal(d.action.action, action) and torch.allclose(d.action.param, param)
        assert torch.equal(d.center, center) and torch.allclose(d.sigma, sigma[:, None])
        assert bool(torch.isinf(d.beta).all()) and torch.allclose(ex.stats()["explore/epsilon"], torch.full((4,), eps))
        # one step of reward 1 (the width narrows as m rises), then the episode ends
        feed(ex, [1.0] * 4)
        feed(ex, [1.0] * 4, terminated=[True] * 4)
    assert ex.episodes.tolist() == [6] * 4 and bool((ex.sigma_now() < 0.3 - 1e-3).all())  # m > 0: narrower than G(0)


def test_meta_epsilon_random_params_are_uniform_on_the_random_choices_only():
    space = ParamActionSpace.uniform(3, 1, -1.0, 1.0)
    ex = MetaExplorer(2000, 3, 1, choice="epsilon", epsilon_initial=0.5, epsilon_final=0.5, random_params=True,
                      sigma_max=0.5, sigma_zero=0.1)
    q = torch.tensor([[0.0, 1.0, 0.5]]).expand(2000, 3)
    theta = torch.full((2000, 3, 1), 0.4)
    gen = torch.Generator().manual_seed(0)
    d = ex.act(torch.ones(2000, 1), q, theta, space, gen)
    mine = torch.Generator().manual_seed(0)
    explore = torch.rand(2000, generator=mine) < 0.5
    random_action = torch.randint(0, 3, (2000,), generator=mine)
    assert torch.equal(d.action.action, torch.where(explore, random_action, torch.ones(2000, dtype=torch.long)))
    greedy = d.action.param[~explore, 0]
    assert abs(greedy.mean().item() - 0.4) < 0.02 and abs(greedy.std().item() - 0.1) < 0.01  # N(0.4, G(0)^2)
    spread = d.action.param[explore, 0]
    assert abs(spread.mean().item()) < 0.06 and abs(spread.std().item() - 2 / math.sqrt(12)) < 0.03  # U(-1, 1)


def test_meta_softmax_choice_keeps_its_draws_and_counts_no_episodes():
    """The default choice draws exactly as before the option existed (a fixed explorer at F(0), G(0))."""
    space = ParamActionSpace.uniform(6, 1, -100, 100)
    a, b = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    ex = MetaExplorer(2, 6, 1)
    got = ex.act(torch.ones(2, 1), torch.arange(12.0).view(2, 6), torch.zeros(2, 6, 1), space, a)
    from torchparam.explore import FixedExplorer
    want = FixedExplorer(2, 6, 1, beta=5.0, sigma=19.8).act(torch.ones(2, 1), torch.arange(12.0).view(2, 6),
                                                            torch.zeros(2, 6, 1), space, b)
    assert torch.equal(got.action.action, want.action.action) and torch.allclose(got.action.param, want.action.param)
    feed(ex, [1.0, 1.0], terminated=[True, True])
    assert ex.episodes.tolist() == [0, 0] and "explore/epsilon" not in ex.stats()


def test_meta_checkpoint_from_before_the_choice_loads_with_the_configs_epsilon():
    old = MetaExplorer(2, 6, 1)
    feed(old, [1.0, 2.0])
    state = {k: v for k, v in old.state_dict().items() if k not in ("epsilon_initial", "epsilon_final", "episodes")}
    new = MetaExplorer(2, 6, 1, choice="epsilon", epsilon_final=0.05)
    new.load_state_dict(state)
    assert torch.allclose(new.epsilon_final, torch.tensor([0.05, 0.05])) and new.episodes.tolist() == [0, 0]
    assert torch.equal(new.m, old.m)


def test_fill_missing_buffers_zeroes_counters_keeps_config_values_and_leaves_present_ones():
    ex = MetaExplorer(2, 6, 1, choice="epsilon", epsilon_final=0.05)
    ex.episodes.fill_(7)
    ex.episode_return.fill_(3.0)  # the module's own values are not what a missing counter starts from
    state = {"x.m": torch.tensor([3.0, 4.0]), "x.episodes": torch.tensor([1, 2])}
    fill_missing_buffers(ex, state, "x.", zero=("episode_return", "episodes"), kept=("epsilon_final",))
    assert state["x.episodes"].tolist() == [1, 2]  # present: untouched
    assert state["x.episode_return"].tolist() == [0.0, 0.0]
    assert torch.equal(state["x.epsilon_final"], ex.epsilon_final)
    assert state["x.epsilon_final"].data_ptr() != ex.epsilon_final.data_ptr()  # a copy, not the live buffer
    assert set(state) == {"x.m", "x.episodes", "x.episode_return", "x.epsilon_final"}


def test_meta_epsilon_choice_from_the_command_line_config():
    register_configs()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=["explorer=meta", "explorer.choice=epsilon", "explorer.random_params=true",
                                           "explorer.epsilon_episodes=10"])
    ex = build(cfg.explorer, runs=2, num_actions=3, num_params=1)
    assert ex.choice == "epsilon" and ex.random_params and ex.epsilon_episodes == 10
