import math

import pytest
import torch

from torchparam.envs import EngagementTask, Schedule
from torchparam.envs.base import ScheduledTask
from torchparam.envs.engagement import MAX_GRID_POINTS, Dynamics, engagement_step
from torchparam.errors import ConfigError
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


def test_h_zero_leaves_engagement_and_the_branch_turns_there():
    """At H = 0 both branches give E; on either side of it each applies its own rate (at E = 3 the rising
    gain 0.1 (10 - 3) = 0.7 is nearly five times the falling gain 0.05 (3 - 0) = 0.15)."""
    def param_for(h):  # H = 2 (exp(-d^2 / (2 sigma*^2)) - 0.5) with sigma* = 10, solved for d = x - mu*
        return -20.0 + 10.0 * math.sqrt(-2.0 * math.log(h / 2.0 + 0.5))

    assert step_once(1, param_for(0.0), e=3.0)[0] == pytest.approx(3.0, abs=1e-5)
    assert step_once(1, param_for(0.01), e=3.0)[0] == pytest.approx(3.0 + 0.7 * 0.01, abs=1e-5)
    assert step_once(1, param_for(-0.01), e=3.0)[0] == pytest.approx(3.0 + 0.15 * -0.01, abs=1e-5)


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
    ({"alternate": [["b2", 0.0]]}, "must be an action name"),
])
def test_bad_configuration_raises_naming_the_key(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EngagementTask(1, **kwargs)


@pytest.mark.parametrize("kwargs, message", [
    # the schedule: each entry [start, action, param], starts integers from 0 on, increasing
    ({"schedule": [[0, "a1", math.nan]]}, "env.schedule[0].param must be a finite number, got nan"),
    ({"schedule": [[0, "a1", 0.0], [20, "a2", math.inf]]}, "env.schedule[1].param must be a finite number, got inf"),
    ({"schedule": []}, "env.schedule must be null (alternate every env.switch_period steps) or a non-empty list"),
    ({"schedule": "a1"}, "env.schedule must be null"),
    ({"schedule": [[0, "a1", 0.0], [2.5, "a2", 1.0]]}, "env.schedule[1].start must be an integer >= 0, got 2.5"),
    ({"schedule": [[0, "a1", 0.0, 7]]}, "env.schedule[0] must be [start, action, param] (3 items), got"),
    ({"schedule": [[0, "a1"]]}, "env.schedule[0] must be [start, action, param] (3 items), got [0, 'a1']"),
    ({"schedule": [{"start": 0, "action": "a1", "param": 0.0, "sigma": 3}]}, "exactly the keys"),
    ({"schedule": [{"start": 0, "action": "a1"}]}, "exactly the keys"),
    ({"schedule": [[0, "a1", 0.0], [50, "a2", 1.0], [40, "a3", 2.0]]},
     "env.schedule[2].start must be > 50 (start steps must increase strictly), got 40"),
    ({"schedule": [[0, "x1", 0.0]]}, "env.schedule[0].action must be an action name 'a1'..'a6'"),
    ({"schedule": [[0, True, 0.0]]}, "env.schedule[0].action must be an action name"),
    ({"schedule": [[0, "a1", "50"]]}, "env.schedule[0].param must be a finite number, got '50'"),
    ({"alternate": [["a1", math.nan]]}, "env.alternate[0].param must be a finite number, got nan"),
    ({"alternate": []}, "env.alternate must be a non-empty list"),
    # the grid: an integer, at most MAX_GRID_POINTS (every step is linear in it)
    ({"params": "grid", "grid_points": 1e8}, "env.grid_points must be an integer in [2, 10001], got 100000000.0"),
    ({"params": "grid", "grid_points": 20.5}, "env.grid_points must be an integer in [2, 10001], got 20.5"),
    ({"params": "grid", "grid_points": 1}, "env.grid_points must be an integer in"),
    # the constants
    ({"switch_period": 2.5}, "env.switch_period must be a positive integer, got 2.5"),
    ({"e0": 0.0}, "env.e0 must be a finite number in (0, 10], got 0.0"),
    ({"e_max": -1.0}, "env.e_max must be a finite number > 0, got -1.0"),
    ({"eta_up": 2.0}, "env.eta_up must be a finite number in [0, 1], got 2.0"),
    ({"eta_down": math.nan}, "env.eta_down must be a finite number"),
    ({"lam": 1.5}, "env.lam must be a finite number in [0, 1], got 1.5"),
    ({"sigma_star": 0.0}, "env.sigma_star must be a finite number > 0, got 0.0"),
    ({"low": math.inf}, "env.low must be a finite number, got inf"),
    ({"high": -200.0}, "env.high must be a finite number > -100, got -200.0"),
    ({"num_actions": 0.5}, "env.num_actions must be a positive integer, got 0.5"),
    ({"features": "pixels"}, "env.features must be one of ['bias', 'tcds'], got 'pixels'"),
    ({"reward": None}, "env.reward must be one of"),
    # the task ran and could never be solved / every reward was NaN
    ({"low": 0.0, "high": 10.0}, "env.alternate[0]'s optimal parameter must lie in [env.low, env.high] = [0, 10], "
                                 "got -50"),
    ({"schedule": [[0, "a2", 20.0], [10, "a6", 120.0]]}, "env.schedule[1]'s optimal parameter must lie in "
                                                         "[env.low, env.high] = [-100, 100], got 120"),
    ({"reward": "code", "e_min": -10.0, "e0": 0.0}, "env.reward=code divides by the middle of [env.e_min, "
                                                    "env.e_max], which is 0 for [-10, 10]"),
])
def test_loose_input_is_refused_naming_key_expected_and_got(kwargs, message):
    with pytest.raises(ConfigError) as err:
        EngagementTask(1, **kwargs)
    assert message in str(err.value)


def test_runs_must_be_a_positive_integer():
    for runs in (0, 2.5, True):
        with pytest.raises(ConfigError, match="runs must be a positive integer"):
            EngagementTask(runs)


def test_the_largest_grid_is_accepted_and_every_step_is_snapped_to_it():
    env = EngagementTask(2, params="grid", grid_points=MAX_GRID_POINTS)
    env.reset()
    result = env.step(ParamAction(torch.tensor([1, 1]), torch.tensor([[0.013], [-49.99]])))
    assert result.info["clipped"].tolist() == [1.0, 1.0]  # snapped to 0.02 steps


def test_schedules_accept_mappings_lists_and_indices():
    entries = [{"start": 0, "action": "a6", "param": -20}, [400, 1, 20.0]]
    env = EngagementTask(1, schedule=entries)
    assert [env.optimal(t) for t in (0, 399, 400, 10**6)] == [(5, -20.0), (5, -20.0), (1, 20.0), (1, 20.0)]


def test_respond_then_advance_is_step_and_advance_moves_only_the_clock():
    kwargs = dict(switch_period=3, alternate=[["a1", 0.0], ["a3", 10.0]])
    stepped, responded = EngagementTask(4, **kwargs), EngagementTask(4, **kwargs)
    assert isinstance(stepped, ScheduledTask) and not isinstance(object(), ScheduledTask)
    stepped.reset(), responded.reset()
    g = torch.Generator().manual_seed(0)
    for t in range(8):
        action = ParamAction(torch.randint(6, (4,), generator=g), torch.rand(4, 1, generator=g) * 40 - 10)
        a, b = stepped.step(action), responded.respond(action, *responded.optimal(responded.t))
        responded.advance(1)
        assert stepped.t == responded.t == t + 1
        assert torch.equal(a.reward, b.reward) and torch.equal(a.info["engagement"], b.info["engagement"])
    before = responded.engagement.clone()
    responded.advance(5)
    assert responded.t == 13 and torch.equal(responded.engagement, before)
    responded.advance(0)
    assert responded.t == 13
    for k in (-1, 1.5):
        with pytest.raises(ConfigError, match="advance: k must be an integer >= 0"):
            responded.advance(k)


def test_engagement_step_checks_shapes_and_leaves_its_inputs():
    e, action, param = torch.full((3,), 5.0), torch.tensor([1, 1, 0]), torch.tensor([-50.0, 0.0, -50.0])
    e_next, reward = engagement_step(Dynamics(), e, action, param, 1, -50.0)
    assert e.tolist() == [5.0] * 3 and param.tolist() == [-50.0, 0.0, -50.0]
    assert e_next.tolist()[0] == pytest.approx(5.5) and e_next[1] < 5.0 and e_next[2] == pytest.approx(4.75)
    per_run, _ = engagement_step(Dynamics(), e, action, param, torch.tensor([1, 1, 0]), torch.tensor([-50.0] * 3))
    assert per_run[2] == pytest.approx(5.5)
    with pytest.raises(ValueError, match=r"param must be \[3\] like engagement, got shape \[3, 1\]"):
        engagement_step(Dynamics(), e, action, param[:, None], 1, -50.0)
    with pytest.raises(ValueError, match=r"mu_star must be a number, a 0-d tensor or \[3\], got shape \[2\]"):
        engagement_step(Dynamics(), e, action, param, 1, torch.zeros(2))
    with pytest.raises(ValueError, match=r"engagement must be \[R\]"):
        engagement_step(Dynamics(), e[None], action, param, 1, -50.0)


def test_bad_action_batch_raises_value_error():
    env = EngagementTask(2)
    env.reset()
    with pytest.raises(ValueError, match=r"param must be a \[2, 1\] float tensor"):
        env.step(ParamAction(torch.tensor([0, 1]), torch.zeros(2, 2)))


def test_tcds_features_are_the_authors_vector():
    assert EngagementTask(2, features="tcds").reset().tolist() == [[0.0, 1.0, 1.0, 0.0, 0.0]] * 2
