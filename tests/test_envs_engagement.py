import math

import pytest
import torch

from torchparam.envs import EngagementTask, Schedule
from torchparam.spaces import ParamAction


def step_once(action, param, reward="paper", e=5.0, **kw):
    env = EngagementTask(1, reward=reward, schedule=[{"start": 0, "action": "a2", "param": -20.0}], **kw)
    env.reset()
    env.engagement = torch.tensor([e])
    out = env.step(ParamAction(torch.tensor([action]), torch.tensor([[param]])))
    return out.info["engagement"].item(), out.reward.item()


def test_optimal_action_at_optimal_parameter_raises_engagement_by_eta_up():
    e, r = step_once(1, -20.0)  # H = 1: E' = 5 + 0.1 (10 - 5) = 5.5
    assert e == pytest.approx(5.5)
    assert r == pytest.approx(0.3 * 5.5 + 0.7 * 0.5)  # paper reward 2.0


def test_optimal_action_far_from_optimal_parameter_lowers_engagement_through_negative_h():
    e, r = step_once(1, 10.0)  # x - mu* = 30: H = 2 (exp(-4.5) - 0.5) = -0.97778
    h = 2.0 * (math.exp(-900.0 / 200.0) - 0.5)
    assert h == pytest.approx(-0.977782, abs=1e-6)
    assert e == pytest.approx(5.0 + 0.05 * 5.0 * h)  # E - eta2 (0 - E) H = 4.75555
    assert r == pytest.approx(0.3 * e + 0.7 * (e - 5.0))


def test_h_exactly_zero_takes_the_rising_branch():
    x = -20.0 + 10.0 * math.sqrt(2.0 * math.log(2.0))  # exp(...) = 0.5, H = 0
    e, _ = step_once(1, x, e=3.0)
    assert e == pytest.approx(3.0, abs=1e-5)


def test_any_other_action_lowers_engagement_by_eta_down():
    e, r = step_once(4, -20.0)
    assert e == pytest.approx(5.0 - 0.05 * 5.0)
    assert r == pytest.approx(0.3 * 4.75 + 0.7 * -0.25)  # 1.25


def test_code_reward_is_centred_on_five_and_doubles_the_change():
    e, r = step_once(4, -20.0, reward="code")
    assert r == pytest.approx(0.3 * (4.75 - 5.0) / 5.0 + 0.7 * 2.0 * (-0.25))  # -0.365
    e, r = step_once(1, -20.0, reward="code", e=8.0)  # E' = 8 + 0.1 * 2 = 8.2
    assert e == pytest.approx(8.2)
    assert r == pytest.approx(0.3 * 3.2 / 5.0 + 1.4 * 0.2)


def test_engagement_stays_within_bounds_under_extreme_sequences():
    env = EngagementTask(4)
    env.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(500):
        a = torch.randint(0, 6, (4,), generator=g)
        x = torch.rand(4, 1, generator=g) * 200 - 100
        e = env.step(ParamAction(a, x)).info["engagement"]
        assert bool(((e >= 0) & (e <= 10)).all())


def test_grid_mode_snaps_parameters_to_grid():
    e_grid, _ = step_once(1, -21.0, params="grid")  # snapped to -20: H = 1
    assert e_grid == pytest.approx(5.5)


def test_runs_are_independent():
    env = EngagementTask(3, schedule=[[0, "a2", -20.0]])
    env.reset()
    out = env.step(ParamAction(torch.tensor([1, 0, 1]), torch.tensor([[-20.0], [-20.0], [10.0]])))
    singles = [step_once(a, x)[0] for a, x in [(1, -20.0), (0, -20.0), (1, 10.0)]]
    assert out.info["engagement"].tolist() == pytest.approx(singles)


@pytest.mark.parametrize("sigma, ceiling", [(0.0, 10.0), (10.0, 9.1), (19.0, 6.2), (20.0, 5.9)])
def test_fixed_width_ceilings_of_the_task(sigma, ceiling):
    # ALGORITHMS.md sec. 1: optimal action every step, parameters ~ N(mu*, sigma^2)
    runs = 400
    env = EngagementTask(runs, schedule=[[0, "a2", -20.0]])
    env.reset()
    g = torch.Generator().manual_seed(0)
    total = 0.0
    for t in range(1000):
        x = -20.0 + sigma * torch.randn(runs, 1, generator=g)
        e = env.step(ParamAction(torch.full((runs,), 1), x)).info["engagement"]
        if t >= 300:
            total += e.mean().item()
    assert total / 700 == pytest.approx(ceiling, abs=0.1)


def test_schedule_explicit_and_alternating():
    s = Schedule.explicit([{"start": 0, "action": "a6", "param": -20}, {"start": 200, "action": 1, "param": -20}], 6)
    assert s.at(0) == (5, -20.0) and s.at(199) == (5, -20.0) and s.at(200) == (1, -20.0) and s.at(10**6) == (1, -20.0)
    assert s.switch_steps(600) == [200] and s.phases(600) == [(0, 200), (200, 600)]
    alt = Schedule.alternating([("a2", -50), ("a6", 50)], 1000, 6)
    assert [alt.at(t) for t in (0, 999, 1000, 2000, 3999)] == [(1, -50.0), (1, -50.0), (5, 50.0), (1, -50.0), (5, 50.0)]
    assert alt.switch_steps(4000) == [1000, 2000, 3000]


def test_env_follows_switch_period():
    env = EngagementTask(1, switch_period=3, alternate=[["a1", 0.0], ["a3", 10.0]])
    assert [env.optimal(t) for t in range(7)] == [(0, 0.0)] * 3 + [(2, 10.0)] * 3 + [(0, 0.0)]


@pytest.mark.parametrize("kwargs, message", [
    ({"switch_period": 0}, "env.switch_period must be a positive integer, got 0"),
    ({"reward": "mine"}, "env.reward must be one of"),
    ({"params": "lattice"}, "env.params must be one of"),
    ({"schedule": [[0, "a7", 0.0]]}, "outside the task's 6 actions"),
    ({"schedule": [[5, "a1", 0.0]]}, "first entry must start at step 0"),
    ({"schedule": [[0, "a1", 0.0], [0, "a2", 1.0]]}, "must increase strictly"),
    ({"alternate": [["b2", 0.0]]}, "an action is a name"),
])
def test_bad_configuration_raises_naming_the_key(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EngagementTask(1, **kwargs)


def test_bad_action_batch_raises_value_error():
    env = EngagementTask(2)
    env.reset()
    with pytest.raises(ValueError, match=r"param must be a \[2, 1\] float tensor"):
        env.step(ParamAction(torch.tensor([0, 1]), torch.zeros(2, 2)))


def test_tcds_features_are_the_authors_vector():
    assert EngagementTask(2, features="tcds").reset().tolist() == [[0.0, 1.0, 1.0, 0.0, 0.0]] * 2
