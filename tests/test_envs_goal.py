"""Tests of the Robot Soccer Goal domain (torchparam.envs.goal): each rule by hand, agreement with an
independent restatement of the reference's rules (and with the reference itself when its source is
at hand), statistics of scripted policies, and the Gymnasium plumbing."""

from __future__ import annotations

import copy
import math
import os
import re
import sys
import types
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

try:  # the package may not be installed: import from the checkout
    import torchparam.envs.goal  # noqa: F401
except ImportError:  # pragma: no cover - depends on how the tests are launched
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from conftest import stand_in_modules  # noqa: E402

from torchparam.envs.goal import ENV_ID, GoalEnv, register_goal  # noqa: E402

Z1, Z2 = np.zeros(1, np.float32), np.zeros(2, np.float32)
HALF_GOAL = 14.02 / 2


# --------------------------------------------------------------------------------------------
# actions and scripted policies (on unscaled observations)
# --------------------------------------------------------------------------------------------
def kick_to(x: float, y: float = 0.0):
    return 0, (np.array([x, y], np.float32), Z1, Z1)


def shoot_left(y: float):
    return 1, (Z2, np.array([y], np.float32), Z1)


def shoot_right(y: float):
    return 2, (Z2, Z1, np.array([y], np.float32))


def random_policy(obs, t, g):
    """Uniform over the three actions and over each box (from the policy's own generator ``g``)."""
    k = int(g.integers(3))
    return k, (g.uniform([0, -15], [40, 15]).astype(np.float32), g.uniform(-7.01, 7.01, 1).astype(np.float32),
               g.uniform(-7.01, 7.01, 1).astype(np.float32))


def always_left(obs, t, g):
    return shoot_left(HALF_GOAL - 1)  # MP-DQN's initial shoot-left parameter, +6.01


def always_right(obs, t, g):
    return shoot_right(-HALF_GOAL + 1)  # and shoot-right's, -6.01


def kick_then_shoot(obs, t, g):
    """Three kick-to(y_player + 3) (which, the target being (x, x), moves the ball up the pitch and
    towards the diagonal), then a shot at the side of the goal away from the keeper."""
    if t < 3:
        return kick_to(min(max(float(obs[1]) + 3.0, 0.0), 40.0))
    return shoot_left(-5.0 if obs[6] > obs[11] else 5.0)


POLICIES = {"random": random_policy, "shoot_left": always_left, "shoot_right": always_right,
            "kick_then_shoot": kick_then_shoot}


# --------------------------------------------------------------------------------------------
# An independent restatement of gym-goal's rules (gym_goal/envs/goal_env.py, config.py, util.py),
# kept to the reference's structure: discs with 2-D numpy position and velocity vectors, the same
# order of operations and of random draws. It shares no code with torchparam.envs.goal.
# --------------------------------------------------------------------------------------------
def _length(v) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1])


def _into_pi(a):
    while a > np.pi:
        a -= 2 * np.pi
    while a < -np.pi:
        a += 2 * np.pi
    return a


def _heading(source, target) -> float:
    d = target - source
    return math.atan2(d[1], d[0])


def _cos_sin(theta):
    return np.array([np.cos(theta), np.sin(theta)], dtype=np.float64)


def _cap(value, limit):
    return value if -limit <= value <= limit else (-limit if value < -limit else limit)


class _Disc:
    def __init__(self, position, orientation, *, size, decay, noise, accel_max, speed_max, power_rate):
        self.pos = np.array(position, dtype=np.float64)
        self.vel = np.zeros(2)
        self.orientation = orientation
        self.size, self.decay, self.noise = size, decay, noise
        self.accel_max, self.speed_max, self.power_rate = accel_max, speed_max, power_rate


def _player_disc(position, orientation):
    return _Disc(position, orientation, size=0.9, decay=0.4, noise=0.1, accel_max=1.0, speed_max=1.0,
                 power_rate=0.006)


class RestatedGoal:
    """gym-goal's GoalEnv in plain Python (no Gymnasium, no rendering); draws from ``rng``."""

    REACH = 0.9 + 0.7  # kickable distance
    CATCH = 2.0

    def __init__(self, rng, max_time: int = 100):
        self.rng, self.max_time = rng, max_time

    def reset(self):
        start = np.array((0, self.rng.uniform(-15.0, 15.0)))
        facing = _heading(start, np.array((20, 0)))
        self.player = _player_disc(start, facing)
        ball_at = start + (self.REACH - 1e-12) * _cos_sin(facing)
        self.ball = _Disc(ball_at, 0.0, size=0.4, decay=0.94, noise=0.05, accel_max=2.7, speed_max=2.7,
                          power_rate=0.027)
        keeper_at = self.keeper_home(ball_at)
        self.keeper = _player_disc(keeper_at, _heading(keeper_at, ball_at))
        self.time = 0
        return self.observe()

    @staticmethod
    def keeper_home(ball):
        grad = -ball[1] / (20 - ball[0])
        offset = ball[1] - grad * ball[0]
        if ball[0] < 20 - 5.5:
            x = ball[0]
        elif ball[1] < -18.32 / 2:
            x = (-18.32 / 2 - offset) / grad
        else:
            x = (18.32 / 2 - offset) / grad
        x = min(max(x, 14.5), 20)
        y = min(max(grad * x + offset, -18.32 / 2), 18.32 / 2)
        return np.array((x, y))

    def observe(self):
        p, k, b = self.player, self.keeper, self.ball
        return np.concatenate((p.pos, p.vel, [p.orientation], k.pos, k.vel, [k.orientation], b.pos, b.vel))

    # -- the physics
    def push(self, disc, power, theta):
        theta = (1 + self.rng.uniform(-disc.noise, disc.noise)) * theta
        spread = disc.noise * _length(disc.vel)
        jitter = self.rng.uniform(-spread, spread, size=2)
        acc = float(power) * disc.power_rate * _cos_sin(theta) + jitter
        acc = np.array([_cap(acc[0], disc.accel_max), _cap(acc[1], disc.accel_max)])
        disc.vel += acc
        disc.vel = np.array([_cap(disc.vel[0], disc.speed_max), _cap(disc.vel[1], disc.speed_max)])

    def reachable(self):
        return _length(self.player.pos - self.ball.pos) <= self.REACH

    def efficiency(self):
        p = self.player
        off = abs(_into_pi(_heading(p.pos, self.ball.pos) - p.orientation))
        return 1 - 0.25 * off / np.pi - 0.25 * _length(p.pos - self.ball.pos) / self.REACH

    def kick_towards(self, target):
        p, b = self.player, self.ball
        if not self.reachable():
            towards = _heading(p.pos, b.pos)
            if not abs(_into_pi(p.orientation - towards)) < np.pi / 8:
                p.orientation = p.orientation + _into_pi(towards - p.orientation) / (1 + 5.0 * _length(p.vel))
            elif not self.reachable():
                self.push(p, min(max(10, -100), 100), p.orientation)
            return
        wanted = (1 - b.decay) * (target - p.pos) - b.vel
        power = _length(wanted) / (self.efficiency() * b.power_rate)
        relative = np.arctan2(wanted[1], wanted[0]) - p.orientation
        if self.reachable():
            power = min(max(power, -100), 100) * self.efficiency()
            self.push(b, power, p.orientation + relative)

    def keeper_move(self):
        k, b = self.keeper, self.ball
        rest = b.pos + b.vel / (1 - b.decay)
        d = rest - b.pos
        grad = d[1] / d[0] if d[0] != 0.0 else 0
        offset = b.pos[1] - grad * b.pos[0]
        crossing = grad * 40 / 2 + offset
        if rest[0] > 20 and -HALF_GOAL - self.CATCH <= crossing <= HALF_GOAL + self.CATCH and grad != 0:
            perpendicular = -1 / grad
            offset2 = k.pos[1] - perpendicular * k.pos[0]
            x = (offset2 - offset) / (grad - perpendicular)
            point = np.array((x, grad * x + offset))
            self.push(k, 20, _heading(k.pos, point))
            k.orientation = _heading(k.pos, point)
        else:
            k.orientation = _heading(k.pos, rest)
            self.push(k, 8, _heading(k.pos, rest))

    def to_goal(self):
        x, y = self.ball.pos
        if x < 20:
            if y < -HALF_GOAL:
                return _length(self.ball.pos - np.array((20, -HALF_GOAL)))
            if y > HALF_GOAL:
                return _length(self.ball.pos - np.array((20, HALF_GOAL)))
            return 20 - x
        if y < -HALF_GOAL:
            return HALF_GOAL - y
        if y > HALF_GOAL:
            return y - HALF_GOAL
        return 0

    def substep(self, kind, param):
        if kind == 0:
            self.kick_towards(param[0])  # the reference passes the first parameter only: target (x, x)
        else:
            self.kick_towards(np.array((20 + 0.4, min(max(param[0], -HALF_GOAL), HALF_GOAL))))
        self.keeper_move()
        discs = [self.player, self.keeper, self.ball]
        for disc in discs:
            disc.pos += disc.vel
            disc.vel *= disc.decay
        for i, one in enumerate(discs):
            for other in discs[i + 1:]:
                gap = _length(one.pos - other.pos)
                if gap < one.size + other.size:
                    half = (one.size + other.size - _length(one.pos - other.pos)) / 2
                    to_other, to_one = _heading(one.pos, other.pos), _heading(other.pos, one.pos)
                    one.pos += half * _cos_sin(to_one)
                    other.pos += half * _cos_sin(to_other)
                    one.vel *= -1
                    other.vel *= -1
        bx, by = self.ball.pos
        if 20 <= bx <= 22.44 and -HALF_GOAL <= by <= HALF_GOAL:
            return 50, True
        near = _length(self.keeper.pos - self.ball.pos) < self.CATCH
        if (self.rng.random() <= 1.0 and near) or not (0 <= bx <= 20 and -15 <= by <= 15):
            return -self.to_goal(), True
        return 0, False

    def step(self, action):
        kind = int(action[0])
        low = [np.array([0, -15]), np.array([-HALF_GOAL]), np.array([-HALF_GOAL])][kind]
        high = [np.array([40, 15]), np.array([HALF_GOAL]), np.array([HALF_GOAL])][kind]
        param = np.clip(action[1][kind], low, high)
        self.time += 1
        if self.time == self.max_time:
            return self.observe(), -self.to_goal(), True, 0
        substeps = 0
        while True:
            substeps += 1
            reward, done = self.substep(kind, param)
            if done:
                break
            if kind == 0 and self.reachable() and not _length(self.ball.vel) > 0.1:
                break
        return self.observe(), reward, done, substeps


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def place(env: GoalEnv, player, keeper, ball):
    """Put the discs at given (x, y, vx, vy[, orientation]) states (after a reset)."""
    for body, values in ((env._player, player), (env._keeper, keeper), (env._ball, ball)):
        body.x, body.y, body.vx, body.vy = (float(v) for v in values[:4])
        if len(values) > 4:
            body.orientation = float(values[4])


def play(env: GoalEnv, policy, seed: int, policy_seed: int = 0):
    """One episode from reset(seed); returns the list of (obs, reward, terminated, truncated, info)."""
    obs, _ = env.reset(seed=seed)
    g = np.random.default_rng(policy_seed)
    out, t = [(obs, None, None, None, None)], 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, t, g))
        out.append((obs, reward, terminated, truncated, info))
        t += 1
        if terminated or truncated:
            return out


def statistics(policy, episodes: int, seed: int = 0):
    """Goal rate, mean return and its standard error over ``episodes`` (one reset(seed), then resets)."""
    env = GoalEnv()
    g = np.random.default_rng(12345)
    returns = []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed if e == 0 else None)
        total, t = 0.0, 0
        while True:
            obs, reward, terminated, truncated, _ = env.step(policy(obs, t, g))
            total += reward
            t += 1
            if terminated or truncated:
                break
        returns.append(total)
    returns = np.array(returns)
    return float(np.mean(returns == 50)), float(returns.mean()), float(returns.std(ddof=1) / math.sqrt(episodes))


# --------------------------------------------------------------------------------------------
# spaces and reset
# --------------------------------------------------------------------------------------------
def test_action_space_has_the_reference_bounds():
    space = GoalEnv().action_space
    assert isinstance(space[0], gymnasium.spaces.Discrete) and space[0].n == 3
    kick, left, right = space[1].spaces
    np.testing.assert_array_equal(kick.low, np.float32([0, -15]))
    np.testing.assert_array_equal(kick.high, np.float32([40, 15]))
    for box in (left, right):
        np.testing.assert_array_equal(box.low, np.float32([-7.01]))
        np.testing.assert_array_equal(box.high, np.float32([7.01]))


def test_reset_places_player_ball_and_keeper_as_the_reference():
    env = GoalEnv()
    obs, info = env.reset(seed=3)
    assert obs.shape == (14,) and obs.dtype == np.float64 and obs in env.observation_space
    assert info == {"substeps": 0, "macro_steps": 0, "outcome": None, "time_limit": False}
    py = seeding.np_random(3)[0].uniform(-15, 15)  # the only draw of a reset
    assert obs[0] == 0.0 and obs[1] == py
    assert obs[4] == math.atan2(-py, 20.0)  # the player faces the goal's centre
    ball, player, keeper = obs[10:12], obs[0:2], obs[5:7]
    assert np.linalg.norm(ball - player) == pytest.approx(1.6 - 1e-12, abs=1e-12)
    assert math.atan2(ball[1] - py, ball[0]) == pytest.approx(obs[4], abs=1e-12)
    # the keeper stands at x = 14.5 on the line from the ball to (20, 0), facing the ball
    assert keeper[0] == 14.5
    assert keeper[1] == pytest.approx(ball[1] * (20 - 14.5) / (20 - ball[0]), abs=1e-12)
    assert obs[9] == pytest.approx(math.atan2(ball[1] - keeper[1], ball[0] - keeper[0]), abs=1e-12)
    np.testing.assert_array_equal(obs[[2, 3, 7, 8, 12, 13]], 0.0)
    np.testing.assert_array_equal(env.reset(seed=3)[0], obs)


def test_a_start_y_option_places_the_player_and_leaves_the_noise_as_it_was():
    env, free = GoalEnv(), GoalEnv()
    obs, _ = env.reset(seed=3, options={"start_y": 12.5})
    ref, _ = free.reset(seed=3)
    assert obs[1] == env.start_y == 12.5 and obs[0] == 0.0
    assert obs[4] == math.atan2(-12.5, 20.0)  # facing the goal's centre from the new start
    # the random height was drawn and discarded: the next draws are the free episode's
    assert env.np_random.random() == free.np_random.random()
    assert GoalEnv().reset(seed=3, options={})[0][1] == ref[1]


@pytest.mark.parametrize("options, message", [
    ({"start_x": 1.0}, "options may hold only 'start_y', got ['start_x']"),
    ({"start_y": 16.0}, "options['start_y'] must be a number in [-15, 15], got 16.0"),
    ({"start_y": float("nan")}, "must be a number in [-15, 15], got nan"),
    ({"start_y": "1"}, "got '1'"),
])
def test_bad_reset_options_raise_naming_the_key(options, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        GoalEnv().reset(seed=0, options=options)


def test_start_y_is_the_players_starting_height_of_the_current_episode():
    env = GoalEnv()
    assert math.isnan(env.start_y)  # no episode yet
    obs, _ = env.reset(seed=3)
    assert env.start_y == obs[1] == seeding.np_random(3)[0].uniform(-15, 15)
    env.step((1, (np.zeros(2), np.array([0.0]), np.zeros(1))))  # a shot: the ball moves, the start does not
    assert env.start_y == obs[1]
    assert env.reset(seed=4)[0][1] == env.start_y != obs[1]


# --------------------------------------------------------------------------------------------
# each rule, by hand
# --------------------------------------------------------------------------------------------
def test_a_kick_gives_the_ball_the_velocity_that_brings_it_to_rest_at_the_target():
    env = GoalEnv()
    env.reset(seed=0)
    place(env, player=(10, 0, 0, 0, 0.0), keeper=(19, 10, 0, 0, 0.0), ball=(11, 0, 0, 0))
    draws = copy.deepcopy(env.np_random)
    outcome = env._substep(1, np.array([0.0]))  # shoot at (20.4, 0)
    assert outcome is None
    # kick: wanted velocity 0.06 (20.4 - 10, 0 - 0) = (0.624, 0); efficiency 1 - 0.25 * 1 / 1.6
    efficiency = 1 - 0.25 * 0 / np.pi - 0.25 * 1.0 / 1.6
    speed = (1 - 0.94) * (20.4 - 10)
    power = speed / (efficiency * 0.027)
    theta = (1 + draws.uniform(-0.05, 0.05)) * 0.0  # the direction noise is multiplicative: none at 0
    noise = draws.uniform(0, 0, size=2)  # the ball is at rest: no velocity noise
    vx = power * efficiency * 0.027 * np.cos(theta) + noise[0]
    assert vx == pytest.approx(0.624, abs=1e-12)
    assert env._ball.x == pytest.approx(11 + vx, abs=1e-12) and env._ball.y == 0.0
    assert env._ball.vx == pytest.approx(vx * 0.94, abs=1e-12) and env._ball.vy == 0.0
    # the keeper: the ball's path has slope 0, so it walks (power 8) to the rest point (21.4, 0)
    rest = (11 + 0.624 / 0.06, 0.0)
    heading = math.atan2(rest[1] - 10, rest[0] - 19)
    heading_noisy = (1 + draws.uniform(-0.1, 0.1)) * heading
    draws.uniform(0, 0, size=2)
    k = env._keeper
    assert k.orientation == pytest.approx(heading, abs=1e-9)
    assert k.x == pytest.approx(19 + 0.048 * np.cos(heading_noisy), abs=1e-9)
    assert k.y == pytest.approx(10 + 0.048 * np.sin(heading_noisy), abs=1e-9)
    assert k.vx == pytest.approx(0.4 * 0.048 * np.cos(heading_noisy), abs=1e-9)


def test_the_draws_of_a_substep_are_direction_noise_noise_per_push_then_the_catch():
    env = GoalEnv()
    env.reset(seed=1)
    place(env, player=(10, 0, 0, 0, 0.0), keeper=(19, 10, 0, 0, 0.0), ball=(11, 0, 0, 0))
    draws = copy.deepcopy(env.np_random)
    env._substep(1, np.array([0.0]))
    for _ in range(2):  # ball kick, keeper walk: one U(-r, r), two U(-r|v|, r|v|) each
        draws.uniform(-1, 1)
        draws.uniform(0, 0, size=2)
    draws.random()  # the catch (probability 1, drawn anyway)
    assert env.np_random.random() == draws.random()


def test_the_keeper_runs_to_the_foot_of_the_perpendicular_onto_a_shot_at_goal():
    env = GoalEnv()
    env.reset(seed=0)
    place(env, player=(0, 0, 0, 0, 0.0), keeper=(19, -3, 0, 0, 0.0), ball=(15, 1, 0.5, 0.1))
    draws = copy.deepcopy(env.np_random)
    env._move_keeper()
    # path: y = 0.2 x - 2 (rest point x = 15 + 0.5 / 0.06 > 20, crossing y = 2 inside 7.01 + 2)
    slope, offset = 0.1 / 0.5, 1 - 0.2 * 15
    x = ((-3 + 19 / slope) - offset) / (slope + 1 / slope)
    target = (x, slope * x + offset)
    assert target[0] == pytest.approx(94 / 5.2) and target[1] == pytest.approx(0.2 * 94 / 5.2 - 2)
    heading = math.atan2(target[1] + 3, target[0] - 19)
    noisy = (1 + draws.uniform(-0.1, 0.1)) * heading
    k = env._keeper
    assert k.orientation == pytest.approx(heading, abs=1e-12)
    assert (k.vx, k.vy) == pytest.approx((0.12 * np.cos(noisy), 0.12 * np.sin(noisy)), abs=1e-12)  # power 20


def test_the_keeper_walks_to_the_rest_point_of_a_ball_going_wide():
    env = GoalEnv()
    env.reset(seed=0)
    place(env, player=(0, 0, 0, 0, 0.0), keeper=(18, 0, 0, 0, 0.0), ball=(10, 5, 0.3, 0.3))
    draws = copy.deepcopy(env.np_random)
    env._move_keeper()  # path y = x - 5 crosses the goal line at 15 > 9.01: walk (power 8) to (15, 10)
    heading = math.atan2(5 + 0.3 / 0.06 - 0, 10 + 0.3 / 0.06 - 18)
    noisy = (1 + draws.uniform(-0.1, 0.1)) * heading
    assert env._keeper.orientation == pytest.approx(heading, abs=1e-12)
    assert (env._keeper.vx, env._keeper.vy) == pytest.approx((0.048 * np.cos(noisy), 0.048 * np.sin(noisy)), abs=1e-12)


def test_a_ball_entering_the_net_is_a_goal_worth_50():
    env = GoalEnv()
    env.reset(seed=0)
    # the player is far from the ball and faces away from it: it only turns this sub-step
    place(env, player=(5, 0, 0, 0, math.pi), keeper=(15, 14, 0, 0, 0.0), ball=(19.5, 0, 1.0, 0))
    obs, reward, terminated, truncated, info = env.step(shoot_left(0.0))
    assert (reward, terminated, truncated, info["outcome"], info["substeps"]) == (50.0, True, False, "goal", 1)
    assert obs[10] == 20.5


def test_the_keeper_catches_a_ball_within_two_and_the_reward_is_minus_the_distance():
    env = GoalEnv()
    env.reset(seed=0)
    place(env, player=(5, 0, 0, 0, math.pi), keeper=(18, 1.5, 0, 0, 0.0), ball=(18, 0, 0, 0))
    obs, reward, terminated, _, info = env.step(shoot_left(0.0))
    assert (terminated, info["outcome"], info["substeps"]) == (True, "caught", 1)
    assert reward == -(20 - 18.0)  # the ball at rest stays at x = 18


def test_touching_the_keeper_is_always_a_catch():
    env = GoalEnv()
    env.reset(seed=0)
    # the ball runs into the keeper: they are pushed to 1.3 apart, inside the catch distance 2
    place(env, player=(5, 0, 0, 0, math.pi), keeper=(18, 0, 0, 0, math.pi), ball=(16.5, 0, 0.5, 0))
    obs, reward, terminated, _, info = env.step(shoot_left(0.0))
    assert info["outcome"] == "caught" and info["substeps"] == 1
    assert np.hypot(obs[10] - obs[5], obs[11] - obs[6]) == pytest.approx(1.3)
    assert obs[12] < 0  # both velocities were reversed


def test_a_ball_leaving_the_field_ends_the_episode_with_minus_its_distance_to_the_goal():
    env = GoalEnv()
    env.reset(seed=0)
    place(env, player=(5, 0, 0, 0, math.pi), keeper=(19, 0, 0, 0, 0.0), ball=(10, 14.5, 0, 1.0))
    obs, reward, terminated, _, info = env.step(shoot_left(0.0))
    assert (terminated, info["outcome"]) == (True, "out")
    assert reward == pytest.approx(-math.hypot(10 - 20, 15.5 - HALF_GOAL), abs=1e-12)


def test_a_fast_ball_can_jump_over_the_net_and_scores_nothing():
    env = GoalEnv()
    env.reset(seed=0)
    place(env, player=(5, 0, 0, 0, math.pi), keeper=(15, 14, 0, 0, 0.0), ball=(19.9, 0, 2.6, 0))
    obs, reward, terminated, _, info = env.step(shoot_left(0.0))
    assert obs[10] == pytest.approx(22.5) and info["outcome"] == "out" and reward == 0.0


@pytest.mark.parametrize("y, distance", [(-10.0, HALF_GOAL + 10.0), (10.0, 10.0 - HALF_GOAL)])
def test_behind_the_goal_line_the_distance_below_the_goal_counts_the_goal_width(y, distance):
    env = GoalEnv()
    env.reset(seed=0)
    place(env, player=(5, 0, 0, 0, math.pi), keeper=(15, 0, 0, 0, 0.0), ball=(19.9, y, 0.6, 0))
    _, reward, terminated, _, info = env.step(shoot_left(0.0))
    assert info["outcome"] == "out" and reward == pytest.approx(-distance, abs=1e-12)


def test_the_time_limit_step_is_not_executed_and_pays_minus_the_distance():
    env = GoalEnv(max_steps=1)
    obs0, _ = env.reset(seed=5)
    obs, reward, terminated, truncated, info = env.step(kick_to(10.0))
    np.testing.assert_array_equal(obs, obs0)
    assert (terminated, truncated, info["outcome"], info["substeps"], info["time_limit"]) == \
        (True, False, "time_limit", 0, True)
    bx, by = obs0[10], obs0[11]
    corner = (20.0, math.copysign(HALF_GOAL, by))
    expected = 20 - bx if abs(by) <= HALF_GOAL else math.hypot(bx - corner[0], by - corner[1])
    assert reward == pytest.approx(-expected, abs=1e-12)


def test_the_default_limit_ends_the_episode_at_the_100th_step_after_99_executed():
    env = GoalEnv()
    env.reset(seed=0)
    for step in range(1, 100):
        # keep the ball still next to a player that stands still, far from the keeper
        place(env, player=(5, 0, 0, 0, 0.0), keeper=(19, 12, 0, 0, 0.0), ball=(6, 0, 0, 0))
        env._keeper.orientation = 0.0
        obs, reward, terminated, _, info = env.step(kick_to(5.0))  # target (5, 5): a short kick up
        assert not terminated and info["macro_steps"] == step and info["substeps"] >= 1
    obs, reward, terminated, _, info = env.step(kick_to(5.0))
    assert terminated and info == {"substeps": 0, "macro_steps": 100, "outcome": "time_limit", "time_limit": True}


def test_kick_to_ignores_y_and_the_two_shots_are_the_same_action():
    for seed in range(5):
        a = play(GoalEnv(), lambda o, t, g: kick_to(6.0, -15.0) if t == 0 else shoot_left(3.0), seed)
        b = play(GoalEnv(), lambda o, t, g: kick_to(6.0, 15.0) if t == 0 else shoot_right(3.0), seed)
        assert len(a) == len(b)
        for (oa, ra, *_), (ob, rb, *_) in zip(a, b):
            np.testing.assert_array_equal(oa, ob)
            assert ra == rb


def test_parameters_outside_their_bounds_are_clipped():
    a = play(GoalEnv(), lambda o, t, g: (0, (np.array([100.0, -99.0]), Z1, Z1)) if t == 0 else shoot_left(9.0), 2)
    b = play(GoalEnv(), lambda o, t, g: kick_to(40.0) if t == 0 else shoot_left(7.01), 2)
    for (oa, ra, *_), (ob, rb, *_) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb


@pytest.mark.parametrize("action", [(3, (Z2, Z1, Z1)), (0.5, (Z2, Z1, Z1)), (0, (Z1, Z1, Z1)),
                                    (1, (Z2, np.array([np.nan]), Z1)), (1, Z1), "kick"])
def test_malformed_actions_raise(action):
    env = GoalEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="GoalEnv.step"):
        env.step(action)


def test_step_before_reset_and_bad_options_raise():
    with pytest.raises(RuntimeError, match="reset"):
        GoalEnv().step(kick_to(1.0))
    with pytest.raises(ValueError, match="max_steps"):
        GoalEnv(max_steps=0)
    with pytest.raises(ValueError, match="render_mode"):
        GoalEnv(render_mode="human")


# --------------------------------------------------------------------------------------------
# observation options
# --------------------------------------------------------------------------------------------
def test_scaled_observation_is_mp_dqns_map_with_the_float32_bounds():
    raw, _ = GoalEnv().reset(seed=4)
    scaled, _ = GoalEnv(scale=True).reset(seed=4)
    low = np.float32([0, -15, -1, -1, -np.pi, 0, -15, -1, -1, -np.pi, 0, -15, -3, -3]).astype(np.float64)
    high = np.float32([20, 15, 1, 1, np.pi, 20, 15, 1, 1, np.pi, 20, 15, 3, 3]).astype(np.float64)
    np.testing.assert_array_equal(scaled, 2.0 * (raw - low) / (high - low) - 1.0)
    assert scaled[0] == -1.0 and scaled[5] == pytest.approx(0.45)
    assert GoalEnv(scale=True).observation_space.contains(scaled)


def test_extra_features_are_mp_dqns_keeper_and_ball_features():
    env = GoalEnv(extra_features=True)
    obs, _ = env.reset(seed=6)
    assert obs.shape == (17,) and env.observation_space.shape == (17,)
    diff = obs[10:12] - obs[5:7]
    np.testing.assert_allclose(obs[14:16], diff / np.linalg.norm(diff), atol=1e-15)
    slope = (obs[6] - obs[11]) / (obs[5] - obs[10])
    assert obs[16] == pytest.approx(np.clip(slope * 20 + obs[11] - slope * obs[10], -HALF_GOAL, 14.02))
    scaled, _ = GoalEnv(extra_features=True, scale=True).reset(seed=6)
    assert scaled[16] == pytest.approx(2 * (obs[16] + np.float32(7.01)) / (np.float32(14.02) + np.float32(7.01)) - 1)


def test_render_rgb_array():
    env = GoalEnv(render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (600, 449, 3) and image.dtype == np.uint8
    assert GoalEnv().render() is None


# --------------------------------------------------------------------------------------------
# Gymnasium plumbing
# --------------------------------------------------------------------------------------------
def test_check_env_passes_with_only_the_expected_warnings():
    register_goal()
    for kwargs in ({}, {"scale": True, "extra_features": True}):
        env = gymnasium.make(ENV_ID, **kwargs)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
        messages = [str(w.message) for w in caught]
        # the reference's parameter boxes are not normalised, and positions are unbounded (declared
        # as infinite bounds); the checker advises on both, and nothing else may warn
        expected = ("symmetric and normalized", "infinity", "alternative render modes")
        assert all(any(e in m for e in expected) for m in messages), messages


def test_register_goal_is_idempotent_and_makes_the_env():
    register_goal()
    register_goal()
    env = gymnasium.make(ENV_ID)
    assert isinstance(env.unwrapped, GoalEnv)
    assert env.spec.max_episode_steps is None  # the env ends its episodes at the 100th step itself
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, GoalEnv().reset(seed=0)[0])


def test_the_gym_adapter_runs_two_copies():
    from torchparam.envs.gym_adapter import GymAdapter
    from torchparam.spaces import ParamAction

    register_goal()
    for kwargs in ({}, {"rescale": True, "make_kwargs": {"scale": True, "extra_features": True}}):
        env = GymAdapter(2, id=ENV_ID, seed=0, **kwargs)
        try:
            assert (env.space.num_actions, env.space.num_params) == (3, 2)
            obs = env.reset()
            assert obs.shape == (2, env.obs_dim) and env.obs_dim in (14, 17)
            ended = 0
            for _ in range(6):
                result = env.step(ParamAction(torch.tensor([0, 1]), torch.tensor([[0.2, 0.0], [0.5, 0.0]])))
                assert result.obs.shape == (2, env.obs_dim) and torch.isfinite(result.reward).all()
                ended += int((result.terminated | result.truncated).sum())
            assert ended >= 6  # the shots end an episode every step
        finally:
            env.close()


# --------------------------------------------------------------------------------------------
# agreement with the restatement (and the reference itself)
# --------------------------------------------------------------------------------------------
def assert_same_episode(make_other, policy, seed: int, max_steps: int = 100):
    """GoalEnv and another implementation drawing from the same Generator give equal trajectories; returns the
    episode's length and GoalEnv's outcome."""
    env = GoalEnv(max_steps=max_steps)
    obs, _ = env.reset(seed=seed)
    other = make_other(seeding.np_random(seed)[0])
    o2 = other.reset()
    np.testing.assert_array_equal(obs, o2)
    g1, g2 = np.random.default_rng(seed + 7), np.random.default_rng(seed + 7)
    t = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, t, g1))
        o2, r2, d2, s2 = other.step(policy(o2, t, g2))
        np.testing.assert_array_equal(obs, o2, err_msg=f"seed {seed} step {t}")
        assert (reward, terminated, info["substeps"]) == (r2, d2, s2), f"seed {seed} step {t}"
        assert not truncated
        t += 1
        if terminated:
            return t, info["outcome"]


#: the ends each policy reaches over the seeds compared (so the comparison covers those rules)
REACHED = {"random": {"out", "caught"}, "shoot_left": {"caught"}, "shoot_right": {"caught"},
           "kick_then_shoot": {"goal", "caught", "out"}}


@pytest.mark.parametrize("name", list(POLICIES))
def test_equal_trajectories_with_the_restatement(name):
    seeds = range(40) if name != "kick_then_shoot" else range(12)
    ends = [assert_same_episode(RestatedGoal, POLICIES[name], seed) for seed in seeds]
    assert REACHED[name] <= {outcome for _, outcome in ends}
    if name == "kick_then_shoot":
        assert max(length for length, _ in ends) >= 4  # three kicks, then the shot


def test_equal_trajectories_with_the_restatement_up_to_a_short_time_limit():
    ends = [assert_same_episode(lambda rng: RestatedGoal(rng, max_time=3), kick_then_shoot, seed, max_steps=3)
            for seed in range(12)]
    assert (3, "time_limit") in ends  # the third step ends the episode before its kick runs


@pytest.mark.slow
@pytest.mark.parametrize("name", list(POLICIES))
def test_equal_trajectories_with_the_restatement_many_seeds(name):
    for seed in range(1000, 1400):
        assert_same_episode(RestatedGoal, POLICIES[name], seed)


def _reference_goal_env():
    """gym-goal's GoalEnv, loaded from the checkout named by $GYM_GOAL_SRC under stand-in gym/pygame modules."""
    src = os.environ.get("GYM_GOAL_SRC")
    if not src or not Path(src, "gym_goal", "envs", "goal_env.py").exists():
        pytest.skip("set GYM_GOAL_SRC to a checkout of cycraig/gym-goal to compare with the reference itself")
    gym = types.ModuleType("gym")
    gym.Env = object
    gym.spaces = gymnasium.spaces
    gym.error = types.SimpleNamespace(InvalidAction=ValueError)
    gym.utils = types.ModuleType("gym.utils")
    gym.utils.seeding = types.SimpleNamespace(np_random=lambda seed=None: (np.random.RandomState(seed), seed))
    gym.envs = types.ModuleType("gym.envs")
    gym.envs.registration = types.SimpleNamespace(register=lambda **kwargs: None)
    stand_ins = {"gym": gym, "gym.spaces": gymnasium.spaces, "gym.error": gym.error, "gym.utils": gym.utils,
                 "gym.utils.seeding": gym.utils.seeding, "gym.envs": gym.envs,
                 "gym.envs.registration": gym.envs.registration, "pygame": types.ModuleType("pygame")}
    with stand_in_modules(src, stand_ins):
        from gym_goal.envs.goal_env import GoalEnv as Reference

    class FromGenerator:  # the reference's RandomState calls, served by a Gymnasium Generator
        def __init__(self, gen):
            self.uniform, self.random_sample = gen.uniform, gen.random

    class Adapted:
        def __init__(self, gen):
            with warnings.catch_warnings():  # its float64 bounds of float32 boxes
                warnings.simplefilter("ignore")
                self.env = Reference()
            self.env.np_random = FromGenerator(gen)

        def reset(self):
            return self.env.reset()[0]

        def step(self, action):
            (obs, substeps), reward, done, _ = self.env.step(action)
            return obs, reward, done, substeps

    return Adapted


@pytest.mark.parametrize("name", list(POLICIES))
def test_equal_trajectories_with_the_reference_itself(name):
    make = _reference_goal_env()
    for seed in range(10):
        assert_same_episode(make, POLICIES[name], seed)


# --------------------------------------------------------------------------------------------
# statistics of scripted policies
# --------------------------------------------------------------------------------------------
# The reference's numbers: gym-goal's GoalEnv (commit 8e142be) run under stand-in gym and pygame
# modules with its own RandomState (gym 0.10.5's seeding: env.seed(0), then 1000 env.reset()), the
# policies above with the random policy drawing from default_rng(12345).
# (goal rate, mean return, standard error of the mean return) over 1000 episodes:
REFERENCE_1000 = {
    "random": (0.001, -8.0955, 0.0862),
    "shoot_left": (0.0, -7.3196, 0.0319),
    "shoot_right": (0.0, -7.3567, 0.0325),
    "kick_then_shoot": (0.452, 16.7138, 0.9596),
}


def _agrees(name, episodes):
    rate, mean, se = statistics(POLICIES[name], episodes)
    ref_rate, ref_mean, ref_se = REFERENCE_1000[name]
    se_diff = math.hypot(se, ref_se)  # se is ours over `episodes`, ref_se the reference's over its 1000
    assert abs(mean - ref_mean) <= 4 * se_diff + 1e-9, (name, mean, ref_mean, se_diff)
    p = max(ref_rate, 0.01)
    assert abs(rate - ref_rate) <= 4 * math.sqrt(p * (1 - p) * (1 / episodes + 1 / 1000)), (name, rate, ref_rate)
    return rate, mean


def test_scripted_shooter_statistics_match_the_reference_quickly():
    rate, _ = _agrees("kick_then_shoot", 150)
    assert 0.25 < rate < 0.65
    _agrees("shoot_left", 150)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(POLICIES))
def test_scripted_policy_statistics_match_the_reference_over_1000_episodes(name):
    _agrees(name, 1000)
