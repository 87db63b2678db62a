"""Tests of gym-hybrid's Moving-v0 and Sliding-v0 (torchparam.envs.hybrid): each rule by hand, agreement
with an independent restatement of the reference's rules (and with the reference itself when its source
is at hand), and the Gymnasium plumbing."""

from __future__ import annotations

import math
import os
import types
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from conftest import stand_in_modules
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

import torchparam  # noqa: F401  (registers the Gymnasium ids)
from torchparam.envs.hybrid import MOVING_ID, SLIDING_ID, HybridEnv, MovingEnv, SlidingEnv

ENVS = {"moving": MovingEnv, "sliding": SlidingEnv}


# --------------------------------------------------------------------------------------------
# actions, state placement and policies (on observations)
# --------------------------------------------------------------------------------------------
def accelerate(a: float):
    return 0, np.array([a, 0.0], np.float32)


def turn(t: float):
    return 1, np.array([0.0, t], np.float32)


def brake():
    return 2, np.zeros(2, np.float32)


def place(env: HybridEnv, *, x=0.0, y=0.0, theta=0.0, speed=0.0, target=(0.5, 0.5), steps=0, phi=None):
    """Reset, then put the agent and the target where a hand-computed case wants them."""
    env.reset(seed=0)
    env._x, env._y, env._theta, env._speed, env._steps = x, y, theta, speed, steps
    env._target_x, env._target_y = target
    if phi is not None:
        env._phi = phi


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def random_policy(obs, g):
    """Uniform over the three actions and over the parameter box (from the policy's own generator)."""
    return int(g.integers(3)), g.uniform([0, -1], [1, 1]).astype(np.float32)


def toward_target(obs, g):
    """Turn toward the target while slow, accelerate up to speed 2, brake when the stopping distance
    (about 0.025 v^2 at 0.1 per brake) reaches the target's middle or once inside."""
    x, y, v, c, s, tx, ty, d = (float(o) for o in obs[:8])
    off = _wrap(math.atan2(ty - y, tx - x) - math.atan2(s, c))
    if d < 0.1 or 0.025 * v * v + 0.005 * v > d - 0.05:
        return brake()
    if abs(off) > 0.1:
        return brake() if v > 0.3 else turn(max(-1.0, min(1.0, off / (math.pi / 2))))
    if v < 2:
        return accelerate(min(1.0, (2 - v) / 0.5))
    return turn(off / (math.pi / 2))


def always_accelerate(obs, g):
    return accelerate(1.0)


def always_turn(obs, g):
    return turn(0.3)  # at rest forever: the time limit, or the goal of an agent spawned in the target


POLICIES = {"random": random_policy, "toward_target": toward_target, "always_accelerate": always_accelerate,
            "always_turn": always_turn}


# --------------------------------------------------------------------------------------------
# An independent restatement of gym-hybrid's rules (gym_hybrid/environments.py and agents.py) in
# plain Python floats, sharing no code with torchparam.envs.hybrid. Like the reference, it sets the
# velocity angle phi once and keeps it across episodes. It squares with ** and takes numpy's
# arctan2, as the reference does: x * x and math.atan2 differ from those in rare last bits.
# --------------------------------------------------------------------------------------------
class Restated:
    def __init__(self, rng, sliding: bool):
        self.rng, self.sliding = rng, sliding
        self.phi = 0.0

    def reset(self):
        self.tx, self.ty, _radius = (float(u) for u in self.rng.uniform([-0.9, -0.9, 0.1], [0.9, 0.9, 0.1]))
        self.x, self.y, self.th = (float(u) for u in self.rng.uniform([-1, -1, 0], [1, 1, 2 * math.pi]))
        self.v, self.t = 0.0, 0
        return self.observe()

    def gap(self) -> float:
        return math.sqrt((self.x - self.tx) ** 2 + (self.y - self.ty) ** 2)

    def observe(self) -> list[float]:
        d = self.gap()
        return [self.x, self.y, self.v, math.cos(self.th), math.sin(self.th), self.tx, self.ty, d,
                0.0 if d > 0.1 else 1.0, self.t / 200]

    def step(self, k: int, acceleration: float, rotation: float):
        """Returns (observation, reward, how it ended: None, "goal", "out" or "time")."""
        before = self.gap()
        self.t += 1
        if k == 1:
            self.th = (self.th + math.pi / 2 * max(min(rotation, 1), -1)) % (2 * math.pi)
        elif k == 0:
            push = 0.5 * max(min(acceleration, 1), 0)
            if self.sliding:
                rel = self.phi - self.th
                new_v = math.sqrt(push ** 2 + self.v ** 2 + 2 * push * self.v * math.cos(rel))
                self.phi = self.th + float(np.arctan2(self.v * math.sin(rel), push + self.v * math.cos(rel)))
                self.v = new_v
            else:
                self.v += push
        else:
            self.v = 0.0 if self.v < 0.1 else self.v - 0.1
            if self.sliding and self.v == 0:
                self.phi = self.th
        course = self.phi if self.sliding else self.th
        self.x += 0.005 * self.v * math.cos(course)
        self.y += 0.005 * self.v * math.sin(course)
        after = self.gap()
        if after < 0.1 and self.v == 0:
            return self.observe(), before - after - 0.001 + 1, "goal"
        if abs(self.x) > 1 or abs(self.y) > 1:
            return self.observe(), -1.0, "out"
        if self.t > 200:
            return self.observe(), -1.0, "time"
        return self.observe(), before - after - 0.001, None


def assert_same_episodes(env: HybridEnv, other, policy, seed: int, episodes: int = 2) -> list[str]:
    """``env`` and ``other`` (fed the same Generator) give equal observations, rewards and ends over
    ``episodes`` consecutive episodes; every observation lies in the declared space."""
    obs, _ = env.reset(seed=seed)
    g1, g2 = np.random.default_rng(seed + 7), np.random.default_rng(seed + 7)
    ends = []
    for episode in range(episodes):
        if episode:
            obs, _ = env.reset()
        o2 = other.reset()
        assert obs.tolist() == o2, f"seed {seed} episode {episode} reset"
        t = 0
        while True:
            k, p = policy(obs, g1)
            k2, p2 = policy(np.array(o2), g2)
            obs, reward, terminated, truncated, info = env.step((k, p))
            o2, r2, end = other.step(k2, float(p2[0]), float(p2[1]))
            where = f"seed {seed} episode {episode} step {t}"
            if obs.tolist() != list(o2):
                np.testing.assert_array_equal(obs, o2, err_msg=where)
            assert reward == r2, where
            assert (terminated, truncated) == (end in ("goal", "out"), end == "time"), where
            assert env.observation_space.contains(obs), where
            t += 1
            if terminated or truncated:
                ends.append(end)
                break
    return ends


# --------------------------------------------------------------------------------------------
# reset
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", ENVS.values())
def test_reset_draws_the_target_then_the_agent_in_two_calls(make):
    env = make()
    obs, info = env.reset(seed=42)
    rng = np.random.default_rng(42)  # what Gymnasium's np_random is for a seed
    tx, ty, radius = rng.uniform([-0.9, -0.9, 0.1], [0.9, 0.9, 0.1])
    x, y, theta = rng.uniform([-1, -1, 0], [1, 1, 2 * math.pi])
    distance = math.sqrt((x - tx) ** 2 + (y - ty) ** 2)
    expected = [x, y, 0.0, math.cos(theta), math.sin(theta), tx, ty, distance, float(distance <= 0.1), 0.0]
    assert obs.tolist() == expected and radius == 0.1 and info == {"steps": 0, "outcome": None}
    # an unseeded reset continues the stream: six more draws
    obs, _ = env.reset()
    tx, ty, _ = rng.uniform([-0.9, -0.9, 0.1], [0.9, 0.9, 0.1])
    x, y, theta = rng.uniform([-1, -1, 0], [1, 1, 2 * math.pi])
    assert obs[[0, 1, 5, 6]].tolist() == [x, y, tx, ty] and obs[3] == math.cos(theta)


# --------------------------------------------------------------------------------------------
# each rule by hand
# --------------------------------------------------------------------------------------------
def test_one_acceleration_adds_half_the_parameter_and_moves_along_the_heading():
    env = MovingEnv()
    place(env, x=0.0, y=0.0, theta=0.0, speed=0.0, target=(0.5, 0.0))
    obs, reward, terminated, truncated, info = env.step(accelerate(1.0))
    assert obs[2] == 0.5 and obs[0] == 0.005 * 0.5 and obs[1] == 0.0  # moved 0.0025 along theta = 0
    assert reward == pytest.approx(0.5 - 0.4975 - 0.001, abs=1e-15)  # distance gained less the penalty
    assert obs[9] == 1 / 200 and (terminated, truncated, info) == (False, False, {"steps": 1, "outcome": None})
    obs, *_ = env.step(accelerate(0.25))  # parameters exact in float32, so the sums are exact too
    assert obs[2] == 0.625 and obs[0] == pytest.approx(0.0025 + 0.005 * 0.625, abs=1e-15)


def test_a_turn_adds_max_turn_times_the_parameter_modulo_two_pi_and_the_move_follows():
    env = MovingEnv()
    place(env, x=0.0, y=0.0, theta=0.0, speed=0.2)
    obs, *_ = env.step(turn(1.0))  # a quarter turn; Moving's velocity turns with the heading
    assert env._theta == math.pi / 2 and obs[3] == pytest.approx(0.0, abs=1e-16) and obs[4] == 1.0
    assert obs[1] == pytest.approx(0.001, abs=1e-16) and abs(obs[0]) < 1e-18
    env._theta = 5.0
    env.step(turn(1.0))
    assert env._theta == pytest.approx(5.0 + math.pi / 2 - 2 * math.pi, abs=1e-15)  # wrapped into [0, 2 pi)
    env._theta = 1.0
    env.step((1, np.array([0.0, -3.0], np.float32)))  # outside the box: clipped to -1, as the reference
    assert env._theta == pytest.approx(1.0 - math.pi / 2 + 2 * math.pi, abs=1e-15)


@pytest.mark.parametrize("speed, after", [(0.25, 0.15), (0.1, 0.0), (0.05, 0.0), (0.0, 0.0)])
def test_a_brake_removes_break_value_or_stops_below_it(speed, after):
    env = MovingEnv()
    place(env, speed=speed, target=(0.5, 0.5))
    obs, *_ = env.step(brake())
    assert obs[2] == pytest.approx(after, abs=1e-15) and (after > 0 or obs[2] == 0.0)
    assert obs[0] == pytest.approx(0.005 * after, abs=1e-15)  # the move uses the speed after the brake


@pytest.mark.parametrize("make", ENVS.values())
def test_braking_to_zero_inside_the_target_terminates_with_the_bonus(make):
    env = make()
    place(env, x=0.05, y=0.0, theta=0.0, speed=0.05, target=(0.0, 0.0))
    obs, reward, terminated, truncated, info = env.step(brake())
    # the speed drops to 0 before the move, so the distance stays 0.05: reward = 0 - 0.001 + 1
    assert obs[2] == 0.0 and obs[7] == 0.05 and obs[8] == 1.0
    assert reward == 0.999 and (terminated, truncated, info["outcome"]) == (True, False, "goal")


def test_inside_the_target_but_still_moving_is_no_goal():
    env = MovingEnv()
    place(env, x=0.05, y=0.0, theta=math.pi, speed=0.15, target=(0.0, 0.0))
    obs, reward, terminated, _, info = env.step(brake())  # 0.15 -> 0.05, not 0
    assert obs[2] == pytest.approx(0.05) and obs[8] == 1.0 and not terminated and info["outcome"] is None
    assert reward == pytest.approx(0.005 * 0.05 - 0.001, abs=1e-15)


@pytest.mark.parametrize("make", ENVS.values())
def test_an_agent_spawned_in_the_target_scores_on_its_first_action_unless_it_accelerates(make):
    seed = next(s for s in range(10_000) if make().reset(seed=s)[0][8] == 1.0)
    for action, goal in ((turn(0.7), True), (brake(), True), (accelerate(0.0), True), (accelerate(0.5), False)):
        env = make()
        env.reset(seed=seed)
        obs, reward, terminated, _, info = env.step(action)
        assert terminated == goal and (info["outcome"] == "goal") == goal
        if goal:
            assert reward == pytest.approx(0.999, abs=1e-15)  # no move: only the penalty and the bonus


def test_the_in_target_flag_counts_the_rim_but_the_goal_does_not():
    env = MovingEnv()
    place(env, x=0.0, y=0.0, speed=0.0, target=(0.1, 0.0))
    obs, reward, terminated, _, _ = env.step(turn(0.5))
    assert obs[7] == 0.1 and obs[8] == 1.0  # distance <= 0.1 for the flag
    assert not terminated and reward == -0.001  # distance < 0.1 for the goal


@pytest.mark.parametrize("make", ENVS.values())
def test_leaving_the_field_terminates_with_minus_one(make):
    env = make()
    place(env, x=0.999, y=0.0, theta=0.0, speed=0.5, target=(0.0, 0.0), phi=0.0)
    obs, reward, terminated, truncated, info = env.step(accelerate(0.0))
    assert obs[0] == pytest.approx(1.0015, abs=1e-15) and obs[0] > 1
    assert (reward, terminated, truncated, info["outcome"]) == (-1.0, True, False, "out")
    assert env.observation_space.contains(obs)  # the final observation lies outside the field


@pytest.mark.parametrize("make", ENVS.values())
def test_the_201st_step_is_truncated_with_minus_one(make):
    env = make()
    seed = next(s for s in range(100) if make().reset(seed=s)[0][8] == 0.0)
    env.reset(seed=seed)
    for step in range(1, 201):
        obs, reward, terminated, truncated, info = env.step(turn(0.3))  # at rest: never moves
        assert not (terminated or truncated) and reward == -0.001 and info["steps"] == step
    assert obs[9] == 1.0
    obs, reward, terminated, truncated, info = env.step(turn(0.3))
    assert (reward, terminated, truncated, info) == (-1.0, False, True, {"steps": 201, "outcome": "time_limit"})
    assert obs[9] == 201 / 200 and env.observation_space.contains(obs)


def test_max_step_moves_the_limit_and_a_goal_or_leaving_beats_it_on_the_last_step():
    env = MovingEnv(max_step=3)
    place(env, target=(0.5, 0.5))
    results = [env.step(turn(0.1)) for _ in range(4)]
    assert [r[3] for r in results] == [False, False, False, True]
    place(env, x=0.05, speed=0.05, target=(0.0, 0.0), steps=3)
    _, reward, terminated, truncated, info = env.step(brake())
    assert (reward, terminated, truncated, info["outcome"]) == (0.999, True, False, "goal")
    place(env, x=0.999, speed=0.5, target=(0.0, 0.0), steps=3)
    _, reward, terminated, truncated, info = env.step(accelerate(0.0))
    assert (reward, terminated, truncated, info["outcome"]) == (-1.0, True, False, "out")


def test_movings_speed_has_no_cap():
    env = MovingEnv()
    place(env, x=-0.9, y=0.0, theta=0.0, target=(0.5, 0.5))
    for _ in range(20):
        obs, _, terminated, _, _ = env.step(accelerate(1.0))
    assert obs[2] == 10.0 and not terminated and env.observation_space.contains(obs)


def test_sliding_adds_the_acceleration_as_a_vector():
    env = SlidingEnv()
    # moving up at 0.375 (phi = pi / 2) while facing along x; an acceleration of 0.5 along x: a 3-4-5 triangle
    place(env, x=0.0, y=0.0, theta=0.0, speed=0.375, phi=math.pi / 2, target=(0.5, 0.5))
    obs, *_ = env.step(accelerate(1.0))
    assert obs[2] == pytest.approx(0.625, abs=1e-15) and env._phi == pytest.approx(math.atan2(3, 4), abs=1e-15)
    assert obs[0] == pytest.approx(0.005 * 0.5, abs=1e-15) and obs[1] == pytest.approx(0.005 * 0.375, abs=1e-15)
    assert (obs[3], obs[4]) == (1.0, 0.0)  # the heading is unchanged
    # accelerating against the motion slows it down and keeps its direction
    place(env, theta=math.pi, speed=0.3, phi=0.0, target=(0.5, 0.5))
    obs, *_ = env.step(accelerate(0.25))
    assert obs[2] == pytest.approx(0.175, abs=1e-15) and math.cos(env._phi) == pytest.approx(1.0, abs=1e-15)


def test_sliding_turns_without_turning_the_motion():
    moving, sliding = MovingEnv(), SlidingEnv()
    place(moving, theta=0.0, speed=0.2)
    place(sliding, theta=0.0, speed=0.2, phi=0.0)
    m, *_ = moving.step(turn(1.0))
    s, *_ = sliding.step(turn(1.0))
    assert m[1] == pytest.approx(0.001, abs=1e-16) and s[0] == pytest.approx(0.001, abs=1e-16) and s[1] == 0.0
    assert (m[3], m[4]) == (s[3], s[4])


def test_slidings_brake_keeps_the_direction_and_a_stop_takes_the_heading():
    env = SlidingEnv()
    place(env, theta=0.0, speed=0.25, phi=math.pi / 2, target=(0.5, 0.5))
    obs, *_ = env.step(brake())
    assert obs[2] == pytest.approx(0.15, abs=1e-15) and env._phi == math.pi / 2
    assert obs[1] == pytest.approx(0.005 * 0.15, abs=1e-15) and abs(obs[0]) < 1e-18  # along phi, not theta
    env.step(brake())
    env.step(brake())
    assert env._speed == 0.0 and env._phi == 0.0


@pytest.mark.parametrize("left_over", [0.0, 2.0, -1.3, 7.0])
def test_slidings_left_over_velocity_angle_is_not_observable(left_over):
    """The reference never resets phi; this port does. At rest the agent does not move, and the first
    acceleration from rest sets phi = theta whatever phi was: any left-over phi gives the same episode."""
    env = SlidingEnv()
    obs, _ = env.reset(seed=9)
    restated = Restated(np.random.default_rng(9), sliding=True)
    restated.phi = left_over
    assert obs.tolist() == restated.reset()
    for k, p in (turn(0.4), accelerate(0.0), turn(0.4), brake(), accelerate(0.7), turn(1.0), accelerate(0.3)):
        obs, reward, *_ = env.step((k, p))
        assert (obs.tolist(), reward) == restated.step(k, float(p[0]), float(p[1]))[:2]


def test_the_short_parameter_forms_of_the_reference_are_accepted():
    for long, short in (((0, [0.4, -0.9]), (0, [0.4])), ((1, [0.0, 0.6]), (1, [0.6])), ((2, [0.3, 0.3]), (2, []))):
        a, b = MovingEnv(), MovingEnv()
        a.reset(seed=1)
        b.reset(seed=1)
        a.step(accelerate(0.5))
        b.step(accelerate(0.5))
        assert a.step(long)[0].tolist() == b.step(short)[0].tolist()


@pytest.mark.parametrize("action", [(3, [0.0, 0.0]), (-1, [0.0, 0.0]), (0.5, [0.0, 0.0]), (0, []),
                                    (1, [0.0, 0.0, 0.0]), (0, [np.nan, 0.0]), (1, [0.0, np.nan]), (2, [0, 0, 0]),
                                    "accelerate", (0, "fast")])
def test_malformed_actions_raise(action):
    env = MovingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"MovingEnv.step: action must be .* got"):
        env.step(action)


def test_an_unused_parameter_may_be_nan_as_the_reference_ignores_it():
    env, ref = MovingEnv(), MovingEnv()
    env.reset(seed=0)
    ref.reset(seed=0)
    for nan_action, plain in (((0, [0.5, np.nan]), (0, [0.5, 0.0])), ((2, [np.nan, np.nan]), (2, [0.0, 0.0]))):
        got, want = env.step(nan_action), ref.step(plain)
        assert got[0].tolist() == want[0].tolist() and got[1:4] == want[1:4]  # as if the unused slot were 0
        assert np.isfinite(got[0]).all()


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        SlidingEnv().step(brake())


@pytest.mark.parametrize("key, bad, expected", [
    ("max_turn", 0.0, "a finite number > 0"), ("max_turn", math.inf, "a finite number > 0"),
    ("max_acceleration", -0.5, "a finite number > 0"), ("delta_t", "0.005", "a finite number > 0"),
    ("max_step", 0, "a positive integer"), ("max_step", 2.5, "a positive integer"),
    ("max_step", True, "a positive integer"), ("penalty", -0.001, "a finite number >= 0"),
    ("penalty", math.nan, "a finite number >= 0"), ("break_value", 0.0, "a finite number > 0"),
])
def test_bad_options_raise_naming_the_argument_what_was_expected_and_what_came(key, bad, expected):
    for make in ENVS.values():
        with pytest.raises(ValueError, match=rf"{make.__name__}\.{key} must be {expected}, got {bad!r}"):
            make(**{key: bad})
    with pytest.raises(ValueError, match="render_mode"):
        MovingEnv(render_mode="human")


def test_options_change_the_rules():
    env = SlidingEnv(max_turn=1.0, max_acceleration=2.0, delta_t=0.01, max_step=10, penalty=0.0, break_value=0.5)
    place(env, x=0.0, y=0.0, theta=0.0, target=(0.5, 0.0), phi=0.0)
    obs, reward, *_ = env.step(accelerate(0.5))
    assert obs[2] == 1.0 and obs[0] == 0.01 and reward == pytest.approx(0.01, abs=1e-15)  # no penalty
    obs, *_ = env.step(turn(1.0))
    assert env._theta == 1.0 and obs[9] == 0.2
    obs, *_ = env.step(brake())
    assert obs[2] == 0.5
    assert env.observation_space.high[9] == 1.1


def test_the_observation_space_is_not_the_references_inverted_box():
    env = MovingEnv()
    low, high = env.observation_space.low, env.observation_space.high
    assert (low <= high).all() and env.observation_space.dtype == np.float64
    assert np.isinf(high[[0, 1, 2, 7]]).all() and low[2] == 0.0 and high[9] == 201 / 200


# --------------------------------------------------------------------------------------------
# agreement with the restatement (and the reference itself)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("sliding", [False, True], ids=["moving", "sliding"])
@pytest.mark.parametrize("name", list(POLICIES))
def test_equal_trajectories_with_the_restatement(name, sliding):
    ends = []
    for seed in range(30):
        env = SlidingEnv() if sliding else MovingEnv()
        ends += assert_same_episodes(env, Restated(seeding.np_random(seed)[0], sliding), POLICIES[name], seed)
    # each policy reaches the ends it is there for
    wanted = {"random": {"out"}, "toward_target": {"goal"}, "always_accelerate": {"out"}, "always_turn": {"time"}}
    assert wanted[name] <= set(ends), ends


@pytest.mark.slow
@pytest.mark.parametrize("sliding", [False, True], ids=["moving", "sliding"])
@pytest.mark.parametrize("name", list(POLICIES))
def test_equal_trajectories_with_the_restatement_many_seeds(name, sliding):
    for seed in range(1000, 1500):
        env = SlidingEnv() if sliding else MovingEnv()
        assert_same_episodes(env, Restated(seeding.np_random(seed)[0], sliding), POLICIES[name], seed, episodes=3)


def _reference_envs():
    """gym-hybrid's MovingEnv and SlidingEnv from the checkout named by $GYM_HYBRID_SRC, under a stand-in gym."""
    src = os.environ.get("GYM_HYBRID_SRC")
    if not src or not Path(src, "gym_hybrid", "environments.py").exists():
        pytest.skip("set GYM_HYBRID_SRC to a checkout of thomashirtz/gym-hybrid to compare with the reference itself")
    gym = types.ModuleType("gym")
    gym.Env = object
    gym.logger = types.SimpleNamespace(set_level=lambda level: None)
    gym_spaces = types.ModuleType("gym.spaces")  # its observation Box has low > high: record, do not build
    gym_spaces.Tuple = gym_spaces.Discrete = gym_spaces.Box = lambda *args: args
    gym.spaces = gym_spaces
    gym.utils = types.ModuleType("gym.utils")
    gym.utils.seeding = types.SimpleNamespace(np_random=lambda seed=None: (None, seed))  # replaced below
    gym.envs = types.ModuleType("gym.envs")
    gym.envs.registration = types.SimpleNamespace(register=lambda **kwargs: None)
    stand_ins = {"gym": gym, "gym.spaces": gym_spaces, "gym.utils": gym.utils, "gym.utils.seeding": gym.utils.seeding,
                 "gym.envs": gym.envs, "gym.envs.registration": gym.envs.registration}
    with stand_in_modules(src, stand_ins):
        from gym_hybrid.environments import MovingEnv as RefMoving
        from gym_hybrid.environments import SlidingEnv as RefSliding

    class Adapted:  # the reference, drawing from the Generator it is given, stepped like Restated
        def __init__(self, rng, sliding):
            self.env = (RefSliding if sliding else RefMoving)()
            self.env.np_random = rng

        def reset(self):
            return [float(v) for v in self.env.reset()]

        def step(self, k, acceleration, rotation):
            obs, reward, done, _ = self.env.step((k, [acceleration, rotation]))
            e = self.env
            end = None
            if done:
                end = "goal" if reward > 0 else "out" if abs(e.agent.x) > 1 or abs(e.agent.y) > 1 else "time"
            return [float(v) for v in obs], float(reward), end

    return Adapted


@pytest.mark.parametrize("sliding", [False, True], ids=["moving", "sliding"])
@pytest.mark.parametrize("name", list(POLICIES))
def test_equal_trajectories_with_the_reference_itself(name, sliding):
    make = _reference_envs()
    for seed in range(20):
        env = SlidingEnv() if sliding else MovingEnv()
        assert_same_episodes(env, make(seeding.np_random(seed)[0], sliding), POLICIES[name], seed, episodes=3)


# --------------------------------------------------------------------------------------------
# Gymnasium plumbing
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", [MOVING_ID, SLIDING_ID])
@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_check_env_passes_with_only_the_expected_warnings(env_id, render_mode):
    env = gymnasium.make(env_id, render_mode=render_mode)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = [str(w.message) for w in caught]
    # speed, positions and distance have no bounds (declared infinite): the checker's advice on
    # that is the only warning allowed
    assert all("infinity" in m for m in messages), messages


@pytest.mark.parametrize("env_id, cls", [(MOVING_ID, MovingEnv), (SLIDING_ID, SlidingEnv)])
def test_gymnasium_make_works_after_import_torchparam(env_id, cls):
    env = gymnasium.make(env_id, max_step=50)
    assert isinstance(env.unwrapped, cls) and env.unwrapped.max_step == 50
    assert env.spec is not None and env.spec.max_episode_steps is None  # the env cuts its own episodes
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == cls().reset(seed=0)[0].tolist()
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (10,) and isinstance(reward, float)


def test_render_rgb_array():
    env = SlidingEnv(render_mode="rgb_array")
    assert env.render() is None  # nothing to draw before a reset
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (400, 400, 3) and image.dtype == np.uint8
    assert (image == (255, 128, 128)).all(axis=-1).any() and (image == (25, 76, 230)).all(axis=-1).any()
    assert MovingEnv().render() is None


@pytest.mark.parametrize("env_id", [MOVING_ID, SLIDING_ID])
def test_the_gym_adapter_runs_two_copies_with_the_shared_parameter_box(env_id):
    from torchparam.envs.gym_adapter import GymAdapter
    from torchparam.spaces import ParamAction

    for rescale in (False, True):
        env = GymAdapter(runs=2, id=env_id, seed=0, rescale=rescale)
        try:
            assert (env.space.num_actions, env.space.num_params, env.obs_dim) == (3, 2, 10)
            assert env.layout.kind == "shared"
            obs = env.reset()
            assert obs.shape == (2, 10)
            ended = 0
            for _ in range(60):  # always accelerate: an agent leaves the field within 48 steps
                result = env.step(ParamAction(torch.tensor([0, 0]), torch.tensor([[1.0, 0.0], [1.0, 0.0]])))
                assert result.obs.shape == (2, 10) and torch.isfinite(result.reward).all()
                ended += int((result.terminated | result.truncated).sum())
            assert ended >= 2
        finally:
            env.close()
