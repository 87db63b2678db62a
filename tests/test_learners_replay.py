"""Per-run replay: ring layout, uniform sampling from a generator, n-step windows and Monte-Carlo returns."""

from __future__ import annotations

import pytest
import torch

from torchparam.errors import ConfigError
from torchparam.learners.replay import Experience, PrioritizedRunReplay, RunReplay

pytestmark = pytest.mark.usefixtures("one_thread")


def _add(buf: RunReplay, reward, terminated=None, truncated=None, runs: int = 2):
    reward = torch.as_tensor(reward, dtype=torch.float32).expand(runs)
    no = torch.zeros(runs, dtype=torch.bool)
    term = no if terminated is None else torch.as_tensor(terminated)
    trunc = no if truncated is None else torch.as_tensor(truncated)
    obs = reward.unsqueeze(1).expand(runs, 3).clone()  # the observation records the reward, to check pairings
    buf.add(Experience(obs, torch.zeros(runs, dtype=torch.long), torch.zeros(runs, 2), reward, obs + 0.5, term, trunc))


def test_uniform_sampling_over_the_held_transitions_after_wrapping():
    buf = RunReplay(2, 5, obs_dim=3, param_width=2, gamma=0.9)
    for i in range(8):  # 8 written, the last 5 (rewards 3..7) held
        _add(buf, float(i))
    assert len(buf) == 5
    b = buf.sample(20_000, torch.Generator().manual_seed(0))
    assert b.reward.shape == (2, 20_000) and b.obs.shape == (2, 20_000, 3)
    assert set(b.reward.unique().tolist()) == {3.0, 4.0, 5.0, 6.0, 7.0}
    counts = torch.stack([(b.reward == v).float().mean(1) for v in range(3, 8)])  # [5, R]
    assert (counts - 0.2).abs().max() < 0.015  # 20,000 draws: sd of a frequency is 0.003
    assert torch.equal(b.obs[..., 0], b.reward)  # rows stay paired
    assert not torch.equal(b.slot[0], b.slot[1])  # each run draws its own slots


def test_sampling_is_reproducible_from_the_generator():
    buf = RunReplay(3, 50, obs_dim=3, param_width=2, gamma=0.9)
    for i in range(30):
        _add(buf, float(i), runs=3)
    a = buf.sample(64, torch.Generator().manual_seed(5))
    b = buf.sample(64, torch.Generator().manual_seed(5))
    assert torch.equal(a.slot, b.slot) and torch.equal(a.reward, b.reward)


def test_monte_carlo_returns_are_written_when_the_episode_ends():
    buf = RunReplay(2, 10, obs_dim=3, param_width=2, gamma=0.5)
    _add(buf, 1.0)
    _add(buf, 2.0)
    assert not bool(buf.mc_valid.any())
    _add(buf, 4.0, terminated=[True, False])  # run 0's episode ends; run 1's goes on
    assert buf.mc_return[0, :3].tolist() == [3.0, 4.0, 4.0] and bool(buf.mc_valid[0, :3].all())
    assert not bool(buf.mc_valid[1].any())
    _add(buf, 8.0, truncated=[False, True])  # run 1's ends by truncation after 4 steps; run 0 starts anew
    assert buf.mc_return[1, :4].tolist() == [1 + 1 + 1 + 1.0, 2 + 2 + 2.0, 4 + 4.0, 8.0]
    assert buf.mc_valid[0].tolist()[:4] == [True, True, True, False]


def test_one_step_targets_stop_at_terminations_and_bootstrap_through_truncations():
    buf = RunReplay(1, 10, obs_dim=3, param_width=2, gamma=0.9)
    for r, term, trunc in [(1.0, False, False), (2.0, True, False), (4.0, False, True)]:
        _add(buf, r, terminated=[term], truncated=[trunc], runs=1)
    b = buf.sample(500, torch.Generator().manual_seed(0))
    first = b.obs[0, :, 0]
    for v, discount in {1.0: 0.9, 2.0: 0.0, 4.0: 0.9}.items():  # a time limit still bootstraps
        sel = first == v
        assert bool(sel.any())
        assert torch.equal(b.reward[0, sel], torch.full((int(sel.sum()),), v))
        assert torch.allclose(b.discount[0, sel], torch.tensor(discount))
        assert torch.equal(b.next_obs[0, sel, 0], torch.full((int(sel.sum()),), v + 0.5))  # its own next state


def test_monte_carlo_returns_of_a_second_episode_leave_the_first_and_a_wrap_invalidates():
    buf = RunReplay(1, 4, obs_dim=3, param_width=2, gamma=0.5)
    _add(buf, 2.0, terminated=[True], runs=1)  # episode 1: one step
    _add(buf, 2.0, runs=1)
    _add(buf, 8.0, terminated=[True], runs=1)  # episode 2 starts after episode 1, not at slot 0
    assert buf.mc_return[0, :3].tolist() == [2.0, 2 + 0.5 * 8.0, 8.0] and bool(buf.mc_valid[0, :3].all())
    _add(buf, 1.0, runs=1)  # slot 3, open
    _add(buf, 1.0, runs=1)  # overwrites slot 0 (episode 1): no Monte-Carlo return of the old transition stays
    assert buf.mc_valid[0].tolist() == [False, True, True, False]


def test_n_step_windows_at_sampling_time():
    buf = RunReplay(1, 10, obs_dim=3, param_width=2, gamma=0.5, n_step=3)
    for r, term in [(1.0, False), (2.0, False), (4.0, True), (8.0, False), (16.0, False)]:
        _add(buf, r, terminated=[term], runs=1)
    b = buf.sample(2000, torch.Generator().manual_seed(0))
    expect = {  # first reward -> (n-step reward, discount, bootstrap obs)
        1.0: (1 + 1 + 1.0, 0.0, 4.5),  # 1, 2, 4 (terminal): no bootstrap
        2.0: (2 + 2.0, 0.0, 4.5),
        4.0: (4.0, 0.0, 4.5),
        8.0: (8 + 8.0, 0.25, 16.5),  # the newest transition ends the window: 2 steps
        16.0: (16.0, 0.5, 16.5),
    }
    first = b.obs[0, :, 0]
    for v, (reward, discount, nxt) in expect.items():
        sel = first == v
        assert bool(sel.any())
        assert torch.allclose(b.reward[0, sel], torch.tensor(reward))
        assert torch.allclose(b.discount[0, sel], torch.tensor(discount))
        assert torch.allclose(b.next_obs[0, sel, 0], torch.tensor(nxt))


def test_state_dict_round_trip_keeps_the_count():
    buf = RunReplay(2, 4, obs_dim=3, param_width=2, gamma=0.9)
    for i in range(6):
        _add(buf, float(i))
    other = RunReplay(2, 4, obs_dim=3, param_width=2, gamma=0.9)
    other.load_state_dict(buf.state_dict())
    assert len(other) == 4
    assert torch.equal(other.sample(16, torch.Generator().manual_seed(1)).reward,
                       buf.sample(16, torch.Generator().manual_seed(1)).reward)


def test_errors_name_the_problem():
    with pytest.raises(ConfigError, match="replay.capacity must be .*, got 0"):
        RunReplay(1, 0, obs_dim=1, param_width=1, gamma=0.9)
    buf = RunReplay(1, 4, obs_dim=3, param_width=2, gamma=0.9)
    with pytest.raises(ConfigError, match="empty buffer"):
        buf.sample(4)


def test_prioritized_weights_use_beta_and_wrapped_slots_keep_their_n_step_windows():
    buf = PrioritizedRunReplay(1, 4, obs_dim=3, param_width=2, gamma=0.5, alpha=1.0, beta=0.5, eps=1e-9, n_step=3)
    for i in range(6):  # the last 4 (rewards 2..5) held in slots 2, 3, 0, 1: the newest, 5, in slot 1
        _add(buf, float(i), runs=1)
    buf.update_priorities(torch.tensor([[2, 3, 0, 1]]), torch.tensor([[1.0, 1.0, 1.0, 7.0]]))
    b = buf.sample(20_000, torch.Generator().manual_seed(0))
    # P = 0.1, 0.1, 0.1, 0.7; (N P)^-0.5 / max = sqrt(0.1 / P)
    for v, w in {2.0: 1.0, 3.0: 1.0, 4.0: 1.0, 5.0: (0.1 / 0.7) ** 0.5}.items():
        sel = b.reward[0] == v if v == 5.0 else b.obs[0, :, 0] == v
        assert bool(sel.any())
        torch.testing.assert_close(b.weight[0, sel], torch.full((int(sel.sum()),), w))
    # the windows follow the logical order across the wrap: 3 -> 3 + 0.5 * 4 + 0.25 * 5, 5 alone (the newest)
    for v, reward, discount in ((3.0, 3 + 2 + 1.25, 0.125), (4.0, 4 + 2.5, 0.25), (5.0, 5.0, 0.5)):
        sel = b.obs[0, :, 0] == v
        assert torch.allclose(b.reward[0, sel], torch.tensor(reward))
        assert torch.allclose(b.discount[0, sel], torch.tensor(discount))


def test_prioritized_draws_follow_the_priorities_and_weigh_them_back():
    buf = PrioritizedRunReplay(2, 4, obs_dim=3, param_width=2, gamma=0.9, alpha=0.5, beta=1.0, eps=1e-9)
    for i in range(6):  # 6 written, the last 4 (rewards 2..5, slots 2, 3, 0, 1) held
        _add(buf, float(i))
    b = buf.sample(4, torch.Generator().manual_seed(0))
    assert torch.equal(b.weight, torch.ones(2, 4))  # all at the largest priority so far, 1: uniform
    # priorities 1, 4, 9, 16 for the rewards 2, 3, 4, 5 in run 0; alpha 0.5: draws in proportion 1:2:3:4
    slots_of_reward = torch.tensor([[2, 3, 0, 1], [2, 3, 0, 1]])
    buf.update_priorities(slots_of_reward, torch.tensor([[1.0, 4.0, 9.0, 16.0], [1.0, 1.0, 1.0, 1.0]]))
    b = buf.sample(40_000, torch.Generator().manual_seed(1))
    freq = torch.stack([(b.reward[0] == v).float().mean() for v in (2.0, 3.0, 4.0, 5.0)])
    torch.testing.assert_close(freq, torch.tensor([0.1, 0.2, 0.3, 0.4]), atol=0.01, rtol=0)  # sd 0.0025
    assert torch.equal(b.obs[..., 0], b.reward)  # rows stay paired with their n-step targets
    # (N P(i))^-1 / max: P = 0.1 ... 0.4, so 1/(4 P) / (1/(4 * 0.1)) = 0.1 / P
    want = {2.0: 1.0, 3.0: 0.5, 4.0: 1 / 3, 5.0: 0.25}
    for v, w in want.items():
        torch.testing.assert_close(b.weight[0][b.reward[0] == v], torch.full_like(b.weight[0][b.reward[0] == v], w))
    assert (b.weight[1] == 1).all()  # run 1's priorities are equal
    _add(buf, 6.0)  # a new transition gets the run's largest priority so far
    assert torch.equal(buf.priority[:, 2], buf.max_priority) and buf.max_priority.tolist() == pytest.approx([16, 1])
    with pytest.raises(ConfigError, match="priority_beta must be .*, got 2"):
        PrioritizedRunReplay(1, 4, obs_dim=3, param_width=2, gamma=0.9, beta=2)
