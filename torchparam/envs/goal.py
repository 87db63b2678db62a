"""The Robot Soccer Goal domain (Masson, Ranchod & Konidaris, 2016) as a Gymnasium env.

A pygame-free port of gym-goal (C. J. Bester, MIT licence; repository ``cycraig/gym-goal``, files
``gym_goal/envs/goal_env.py``, ``config.py`` and ``util.py``), itself a port of W. Masson's
``aaai-goal``. The constants, rules, update order and order of random draws are the reference's;
the code is written anew. The optional extra features and the observation scaling follow
``cycraig/MP-DQN`` (``common/goal_domain.py``: ``GoalObservationWrapper``; ``common/wrappers.py``:
``ScaledStateWrapper``), the setting in which the published P-DQN / MP-DQN results on Goal were
obtained. See docs/GOAL.md.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

# --------------------------------------------------------------------------------------------
# Constants (gym-goal's config.py, from the RoboCup soccer server manual 7.07). Lengths in metres
# of the reduced pitch: x runs from the half-way line (0) to the goal line (20), y from -15 to 15.
# --------------------------------------------------------------------------------------------
PLAYER_POWER_RATE, PLAYER_SIZE, PLAYER_RAND = 0.006, 0.9, 0.1
PLAYER_ACCEL_MAX, PLAYER_SPEED_MAX, PLAYER_DECAY = 1.0, 1.0, 0.4
BALL_POWER_RATE, BALL_SIZE, BALL_RAND = 0.027, 0.4, 0.05
BALL_ACCEL_MAX, BALL_SPEED_MAX, BALL_DECAY = 2.7, 2.7, 0.94
MINPOWER, MAXPOWER = -100.0, 100.0
KICKABLE = PLAYER_SIZE + 0.7  # the player can kick a ball whose centre is within this distance
CATCHABLE = 2.0  # the keeper catches a ball whose centre is closer than this
CATCH_PROBABILITY = 1.0
INERTIA_MOMENT = 5.0
PITCH_LENGTH, PITCH_WIDTH = 40.0, 30.0  # only the attacking half (x in [0, 20]) is played
GOAL_AREA_LENGTH, GOAL_AREA_WIDTH = 5.5, 18.32
GOAL_WIDTH, GOAL_DEPTH = 14.02, 2.44
INITIAL_BALL_OFFSET = KICKABLE - 1e-12  # the reference's "machine epsilon": kickable at the start

KICK_TO, SHOOT_GOAL_LEFT, SHOOT_GOAL_RIGHT = 0, 1, 2
ACTION_NAMES = ("kick-to", "shoot-goal-left", "shoot-goal-right")
#: Parameter bounds of each action (the reference's PARAMETERS_MIN / PARAMETERS_MAX).
PARAM_LOW = (np.array([0.0, -PITCH_WIDTH / 2]), np.array([-GOAL_WIDTH / 2]), np.array([-GOAL_WIDTH / 2]))
PARAM_HIGH = (np.array([PITCH_LENGTH, PITCH_WIDTH / 2]), np.array([GOAL_WIDTH / 2]), np.array([GOAL_WIDTH / 2]))

MAX_STEPS = 100  # the reference's max_time: the 100th macro step ends the episode without acting
#: Guard of the sub-step loop, which the reference runs without a bound. It is never reached in
#: practice (see docs/GOAL.md); if it were, the step would end with ``truncated=True``.
MAX_SUBSTEPS = 10_000

OBS_DIM = 14
OBS_NAMES = ("player_x", "player_y", "player_vx", "player_vy", "player_orientation",
             "keeper_x", "keeper_y", "keeper_vx", "keeper_vy", "keeper_orientation",
             "ball_x", "ball_y", "ball_vx", "ball_vy")
FEATURE_NAMES = ("keeper_to_ball_x", "keeper_to_ball_y", "keeper_goal_projection")
# The reference's nominal observation bounds (config.py: LOW_VECTOR = -SHIFT_VECTOR, HIGH_VECTOR =
# SCALE_VECTOR - SHIFT_VECTOR), as stored in its float32 Box, from which MP-DQN's scaling reads
# them; then MP-DQN's bounds of its three extra features (the last upper bound is GOAL_WIDTH, as there).
_SHIFT = np.array([0.0, PITCH_WIDTH / 2, 1.0, 1.0, np.pi] * 2 + [0.0, PITCH_WIDTH / 2, 3.0, 3.0])
_SCALE = np.array([PITCH_LENGTH / 2, PITCH_WIDTH, 2.0, 2.0, 2 * np.pi] * 2 + [PITCH_LENGTH / 2, PITCH_WIDTH, 6.0, 6.0])
NOMINAL_LOW = np.concatenate([-_SHIFT, [-1.0, -1.0, -GOAL_WIDTH / 2]]).astype(np.float32).astype(np.float64)
NOMINAL_HIGH = np.concatenate([_SCALE - _SHIFT, [1.0, 1.0, GOAL_WIDTH]]).astype(np.float32).astype(np.float64)
# Bounds every observation provably keeps: speeds are clipped per component (1 for the players,
# 2.7 for the ball), the keeper's orientation is an atan2; positions and the player's orientation
# (which the reference never wraps) are not bounded.
_INF = math.inf
TRUE_LOW = np.array([-_INF, -_INF, -1.0, -1.0, -_INF, -_INF, -_INF, -1.0, -1.0, -np.pi, -_INF, -_INF, -2.7, -2.7,
                     -1.0, -1.0, -GOAL_WIDTH / 2])
TRUE_HIGH = -TRUE_LOW
TRUE_HIGH[-1] = GOAL_WIDTH

ENV_ID = "torchparam/Goal-v0"


def _norm(x: float, y: float) -> float:
    return math.sqrt(x * x + y * y)


def _wrap(angle: float) -> float:
    """The reference's norm_angle: add or remove whole turns until the angle is in [-pi, pi]."""
    while angle > np.pi:
        angle -= 2 * np.pi
    while angle < -np.pi:
        angle += 2 * np.pi
    return angle


def _clip(value: float, low: float, high: float) -> float:
    return low if value < low else (high if value > high else value)


class _Body:
    """A moving disc: the player, the keeper or the ball (the reference's Entity and subclasses)."""

    __slots__ = ("x", "y", "vx", "vy", "orientation", "size", "decay", "rand", "accel_max", "speed_max", "power_rate")

    def __init__(self, x: float, y: float, orientation: float, *, ball: bool):
        self.x, self.y, self.vx, self.vy, self.orientation = x, y, 0.0, 0.0, orientation
        if ball:
            self.size, self.decay, self.rand = BALL_SIZE, BALL_DECAY, BALL_RAND
            self.accel_max, self.speed_max, self.power_rate = BALL_ACCEL_MAX, BALL_SPEED_MAX, BALL_POWER_RATE
        else:
            self.size, self.decay, self.rand = PLAYER_SIZE, PLAYER_DECAY, PLAYER_RAND
            self.accel_max, self.speed_max, self.power_rate = PLAYER_ACCEL_MAX, PLAYER_SPEED_MAX, PLAYER_POWER_RATE

    def distance(self, other: _Body) -> float:
        return _norm(self.x - other.x, self.y - other.y)

    def angle_to(self, x: float, y: float) -> float:
        return math.atan2(y - self.y, x - self.x)


class GoalEnv(gymnasium.Env):
    """Robot Soccer Goal: score past a keeper with kick-to(x, y), shoot-goal-left(y), shoot-goal-right(y).

    A faithful, pygame-free port of gym-goal (``cycraig/gym-goal``, ``gym_goal/envs/goal_env.py``,
    ``config.py``, ``util.py``; C. J. Bester, MIT), a port of Masson's ``aaai-goal`` for Masson,
    Ranchod & Konidaris (2016), "Reinforcement learning with parameterized actions", AAAI.

    Three discs on the attacking half of a pitch (x in [0, 20], y in [-15, 15], the goal mouth
    |y| <= 7.01 on the line x = 20, the net 2.44 deep): the player (radius 0.9), the keeper (0.9)
    and the ball (0.4). An episode starts with the player at (0, U(-15, 15)) facing the goal's
    centre, the ball just within kicking range (1.6) in front of it and the keeper at x = 14.5 on
    the line from the ball to the goal's centre. One step is a macro action made of sub-steps;
    in each sub-step the player acts, the keeper moves, all three discs move (player, keeper,
    ball), overlapping pairs are pushed apart once, and the end of the episode is checked.

    - ``kick-to(x, y)``: walk to the ball (turn to face it, then dash), and whenever it is
      within 1.6 kick it so that it would come to rest near the target, which is (x, x): the
      reference ignores y (quirk 1); the step lasts until the ball is within reach of the
      player again and slower than 0.1.
    - ``shoot-goal-left(y)`` and ``shoot-goal-right(y)``: the same kick aimed at (20.4, y); the
      step lasts until the episode ends (the player keeps chasing and kicking the ball).

    Rewards: +50 when the ball enters the net; when the keeper catches the ball (centres closer
    than 2), the ball leaves the field or the time runs out, minus the ball's distance to the
    goal mouth; 0 otherwise. Every end is ``terminated=True`` (as in the reference, the time
    limit included); ``truncated`` is only set by the sub-step guard (``MAX_SUBSTEPS``), which
    is never reached in practice.

    Observations are the reference's 14 state values, unscaled, float64: player x, y, vx, vy,
    orientation; keeper x, y, vx, vy, orientation; ball x, y, vx, vy. ``extra_features=True``
    appends MP-DQN's three features (the unit vector from keeper to ball and the keeper's
    projection from the ball onto the goal line: 17 values); ``scale=True`` maps every value
    affinely with the reference's nominal bounds to (nominally) [-1, 1], as MP-DQN's
    ``ScaledStateWrapper``. The declared space holds only bounds every observation keeps
    (velocities, the keeper's orientation; see docs/GOAL.md). ``info`` holds ``substeps`` (the
    reference's second observation), ``macro_steps``, ``outcome`` (``"goal"``, ``"caught"``,
    ``"out"``, ``"time_limit"`` or ``None``) and ``time_limit``. :attr:`start_y` is the player's
    starting height of the current episode, the one random number of a start (for diagnoses:
    ``examples/goal_outcomes.py``).

    Randomness comes only from ``self.np_random``, drawn in the reference's order: U(-15, 15)
    for the start; per acceleration (a kick of the ball, a dash of the player, every keeper
    move) U(-r, r) for the direction then two U(-r |v|, r |v|) (r = 0.1 players, 0.05 ball);
    per sub-step in which the ball is not in the net one U(0, 1) for the catch (its probability
    is 1). Gymnasium's ``np_random`` is a numpy ``Generator``, so the numbers differ from
    gym-goal's ``RandomState`` for the same seed; the dynamics are the same.

    Quirks kept from the reference (each is described in docs/GOAL.md):

    1. kick-to(x, y) aims at (x, x): the reference (and Masson's original) passes only the first
       parameter to its kick_to, where numpy broadcasts it against the player's 2-D position. The
       y parameter is accepted and ignored.
    2. The ``max_steps``-th macro step (the 100th) ends the episode at once: its action is not
       executed, ``substeps`` is 0 and the reward is minus the ball's distance. At most 99
       actions are executed.
    3. Shoot-left and shoot-right are the same action: each takes y in [-7.01, 7.01]. Only the
       agents' initial parameters (left +6.01, right -6.01 in MP-DQN) told them apart.
    4. kick-to's x bound is 40 (the whole pitch) though the field ends at x = 20.
    5. Parameters outside their bounds are clipped, not rejected.
    6. The kick aims from the player's position, not the ball's: the ball is given the
       velocity (0.06 (target - player) - v_ball), within the power limit.
    7. The direction noise is multiplicative: an angle theta becomes (1 + U(-r, r)) theta,
       so its spread grows with |theta| (none for theta = 0, the most for shots near +-pi).
    8. Accelerations and speeds are clipped per component, so speeds reach sqrt(2) times
       their nominal maximum along diagonals.
    9. A collision pushes both discs apart along the line of centres by half the overlap and
       reverses both velocities. The keeper and the ball are pushed to 1.3 apart, less than
       the catch distance 2, so touching the keeper is always a catch.
    10. The keeper's rule: if the ball's predicted rest point lies beyond the goal line and its
        straight path crosses the line within the mouth widened by 2 on each side, the keeper
        runs with power 20 to the foot of the perpendicular from itself onto that path;
        otherwise it walks with power 8 towards the predicted rest point, even far from goal.
        A ball at rest or moving along y only (dx = 0) gets slope 0, and a ball moving along x
        only has slope 0: both get the second rule, even a ball rolling straight into the goal.
    11. The catch check draws a uniform number on every sub-step in which the ball is not in
        the net, although the catch probability is 1.
    12. A ball faster than 2.44 per sub-step in x can jump over the net (past x = 22.44) in one
        sub-step: it is then out of the field, not a goal, and the reward is -0 = 0.
    13. Behind the goal line below the goal (x >= 20, y < -7.01) the distance is 7.01 - y
        (the goal's width more than above it, where it is y - 7.01).
    14. The player's orientation is never wrapped into [-pi, pi].
    15. A goal is checked before a catch, and a catch before leaving the field.

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (a plain numpy drawing of the current state).
        max_steps: the macro step that ends the episode (the reference's ``max_time``, 100).
        scale: return the reference's scaled observation (MP-DQN's ``ScaledStateWrapper``).
        extra_features: append MP-DQN's three keeper and ball features (17 values).

    >>> env = GoalEnv()
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, float(obs[0]), float(obs[5])
    ((14,), 0.0, 14.5)
    >>> obs, reward, terminated, truncated, info = env.step((1, (np.zeros(2), np.array([6.0]), np.zeros(1))))
    >>> terminated, info["outcome"] in ("goal", "caught", "out")
    (True, True)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, *, max_steps: int = MAX_STEPS, scale: bool = False,
                 extra_features: bool = False):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"GoalEnv: render_mode must be None or 'rgb_array', got {render_mode!r}")
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
            raise ValueError(f"GoalEnv: max_steps must be a positive integer, got {max_steps!r}")
        self.render_mode = render_mode
        self.max_steps = int(max_steps)
        self.scale = bool(scale)
        self.extra_features = bool(extra_features)
        self.action_space = spaces.Tuple(
            (
                spaces.Discrete(3),
                spaces.Tuple(tuple(spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
                                   for lo, hi in zip(PARAM_LOW, PARAM_HIGH))),
            )
        )
        dim = OBS_DIM + (3 if self.extra_features else 0)
        low, high = TRUE_LOW[:dim], TRUE_HIGH[:dim]
        if self.scale:
            low, high = self._scaled(low, dim), self._scaled(high, dim)
        self.observation_space = spaces.Box(low, high, (dim,), np.float64)
        # placeholders until the first reset (step refuses to run before it)
        self._player, self._keeper = _Body(0.0, 0.0, 0.0, ball=False), _Body(0.0, 0.0, 0.0, ball=False)
        self._ball = _Body(0.0, 0.0, 0.0, ball=True)
        self._started = False
        self._time = 0
        self.start_y = math.nan

    # ---- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: player at (0, U(-15, 15)), the ball in front of it, the keeper at x = 14.5.

        Args:
            seed: seeds ``self.np_random`` (the source of all randomness).
            options: ``{"start_y": y}`` starts the player at height y in [-15, 15] instead of the
                random one, for probing the task from chosen starts (``examples/goal_open_loop.py``);
                the random height is still drawn and discarded, so the episode's noise is what it
                would have been. Nothing else is read.

        Returns:
            The observation and ``{"substeps": 0, "macro_steps": 0, "outcome": None, "time_limit": False}``.

        Raises:
            ValueError: an ``options`` key other than ``start_y``, or a ``start_y`` that is not a number in [-15, 15].
        """
        start_y = self._start_option(options)
        super().reset(seed=seed)
        py = self.np_random.uniform(-PITCH_WIDTH / 2, PITCH_WIDTH / 2)
        if start_y is not None:
            py = start_y
        player = _Body(0.0, float(py), 0.0, ball=False)
        player.orientation = player.angle_to(PITCH_LENGTH / 2, 0.0)
        ball = _Body(0.0 + INITIAL_BALL_OFFSET * float(np.cos(player.orientation)),
                     float(py) + INITIAL_BALL_OFFSET * float(np.sin(player.orientation)), 0.0, ball=True)
        kx, ky = self._keeper_start(ball.x, ball.y)
        keeper = _Body(kx, ky, 0.0, ball=False)
        keeper.orientation = keeper.angle_to(ball.x, ball.y)
        self._player, self._keeper, self._ball = player, keeper, ball
        self._started = True
        self._time = 0
        self.start_y = float(py)
        return self._obs(), {"substeps": 0, "macro_steps": 0, "outcome": None, "time_limit": False}

    @staticmethod
    def _start_option(options: dict[str, Any] | None) -> float | None:
        """The ``start_y`` of reset's options, checked (None: the random start)."""
        if not options:
            return None
        unknown = sorted(set(options) - {"start_y"})
        if unknown:
            raise ValueError(f"Goal reset: options may hold only 'start_y', got {unknown}")
        y = options["start_y"]
        if isinstance(y, bool) or not isinstance(y, (int, float, np.floating, np.integer)) or \
                not -PITCH_WIDTH / 2 <= float(y) <= PITCH_WIDTH / 2:
            raise ValueError(f"Goal reset: options['start_y'] must be a number in [-15, 15], got {y!r}")
        return float(y)

    def step(self, action):
        """Execute one macro action until it ends (see the class docstring).

        Args:
            action: ``(k, ((x, y), (y_left,), (y_right,)))`` with ``k`` in {0: kick-to, 1: shoot-goal-left,
                2: shoot-goal-right}; only the chosen action's parameters are read, clipped into its box.

        Returns:
            ``(obs, reward, terminated, truncated, info)``.

        Raises:
            ValueError: the action is malformed (index outside {0, 1, 2}, wrong parameter size, NaN).
            RuntimeError: ``step`` before ``reset``.
        """
        if not self._started:
            raise RuntimeError("GoalEnv.step: call reset() first")
        kind, param = self._parse_action(action)
        self._time += 1
        if self._time == self.max_steps:
            info = {"substeps": 0, "macro_steps": self._time, "outcome": "time_limit", "time_limit": True}
            return self._obs(), -self._goal_distance(), True, False, info
        substeps, outcome = 0, None
        ball, player = self._ball, self._player
        while True:
            substeps += 1
            outcome = self._substep(kind, param)
            if outcome is not None:
                break
            if kind == KICK_TO and player.distance(ball) <= KICKABLE and not _norm(ball.vx, ball.vy) > 0.1:
                break  # kick-to ends once the ball is within reach and (nearly) at rest
            if substeps >= MAX_SUBSTEPS:
                break
        reward = 0.0
        if outcome == "goal":
            reward = 50.0
        elif outcome is not None:
            reward = -self._goal_distance()
        truncated = outcome is None and substeps >= MAX_SUBSTEPS
        info = {"substeps": substeps, "macro_steps": self._time, "outcome": outcome, "time_limit": False}
        return self._obs(), float(reward), outcome is not None, bool(truncated), info

    def render(self):
        """Draw the current state as a ``[600, 449, 3]`` uint8 image (``render_mode="rgb_array"``), 20 px a metre."""
        if self.render_mode != "rgb_array" or not self._started:
            return None
        px = 20
        width, height = int((PITCH_LENGTH / 2 + GOAL_DEPTH) * px) + 1, int(PITCH_WIDTH * px)
        image = np.empty((height, width, 3), np.uint8)
        image[:] = (0, 125, 0)
        cols, rows = np.meshgrid(np.arange(width), np.arange(height))
        line = int(PITCH_LENGTH / 2 * px)
        mouth = (np.abs(rows - height / 2) <= GOAL_WIDTH / 2 * px)
        image[:, line] = (255, 255, 255)
        image[mouth & (cols >= line)] = (90, 160, 90)  # the net
        area = int((PITCH_LENGTH / 2 - GOAL_AREA_LENGTH) * px)
        in_area = np.abs(rows - height / 2) <= GOAL_AREA_WIDTH / 2 * px
        image[in_area[:, area], area] = (255, 255, 255)
        for body, colour in ((self._player, (255, 255, 255)), (self._keeper, (255, 0, 0)), (self._ball, (0, 0, 0))):
            inside = (cols - body.x * px) ** 2 + (rows - (body.y + PITCH_WIDTH / 2) * px) ** 2 <= (body.size * px) ** 2
            image[inside] = colour
        return image

    # ---- observation -----------------------------------------------------------------------
    @staticmethod
    def _scaled(values: np.ndarray, dim: int) -> np.ndarray:
        """MP-DQN's map to [-1, 1]: 2 (s - low) / (high - low) - 1, with the reference's float32 bounds."""
        low, high = NOMINAL_LOW[:dim], NOMINAL_HIGH[:dim]
        return 2.0 * (values - low) / (high - low) - 1.0

    def _obs(self) -> np.ndarray:
        p, k, b = self._player, self._keeper, self._ball
        values = [p.x, p.y, p.vx, p.vy, p.orientation, k.x, k.y, k.vx, k.vy, k.orientation, b.x, b.y, b.vx, b.vy]
        if self.extra_features:
            values += self._features()
        obs = np.array(values, dtype=np.float64)
        return self._scaled(obs, obs.shape[0]) if self.scale else obs

    def _features(self) -> list[float]:
        """MP-DQN's GoalObservationWrapper: keeper-to-ball unit vector, keeper's projection on the goal line."""
        k, b = self._keeper, self._ball
        dx, dy = b.x - k.x, b.y - k.y
        length = float(np.linalg.norm(np.array([dx, dy])))
        if k.x == b.x:
            projection = -GOAL_WIDTH / 2 if k.y < b.y else GOAL_WIDTH / 2
        else:
            slope = (k.y - b.y) / (k.x - b.x)
            projection = _clip(slope * PITCH_LENGTH / 2 + (b.y - slope * b.x), -GOAL_WIDTH / 2, GOAL_WIDTH)
        return [dx / length, dy / length, projection]

    # ---- actions ---------------------------------------------------------------------------
    def _parse_action(self, action) -> tuple[int, np.ndarray]:
        try:
            kind, params = action
            kind_int = int(kind)
            if kind_int != kind or not 0 <= kind_int < 3:
                raise ValueError
            param = np.asarray(params[kind_int], dtype=np.float64).reshape(-1)
            if param.shape != PARAM_LOW[kind_int].shape or not np.isfinite(param).all():
                raise ValueError
        except (TypeError, ValueError, IndexError):
            raise ValueError(
                "GoalEnv.step: action must be (k, ((x, y), (y,), (y,))) with k in {0, 1, 2}, the chosen action's "
                f"parameters finite (2 for kick-to, 1 for the shots), got {action!r}"
            ) from None
        return kind_int, np.clip(param, PARAM_LOW[kind_int], PARAM_HIGH[kind_int])

    # ---- dynamics (the reference's rules, float64 scalars) ---------------------------------
    @staticmethod
    def _keeper_start(bx: float, by: float) -> tuple[float, float]:
        """Where the keeper starts: on the line from the ball to the goal's centre, inside the goal area."""
        slope = -by / (PITCH_LENGTH / 2 - bx)
        intercept = by - slope * bx
        if bx < PITCH_LENGTH / 2 - GOAL_AREA_LENGTH:
            x = bx
        elif by < -GOAL_AREA_WIDTH / 2:
            x = (-GOAL_AREA_WIDTH / 2 - intercept) / slope
        else:
            x = (GOAL_AREA_WIDTH / 2 - intercept) / slope
        x = _clip(x, PITCH_LENGTH / 2 - GOAL_AREA_LENGTH, PITCH_LENGTH / 2)
        y = _clip(slope * x + intercept, -GOAL_AREA_WIDTH / 2, GOAL_AREA_WIDTH / 2)
        return x, y

    def _accelerate(self, body: _Body, power: float, theta: float) -> None:
        """Push ``body`` with ``power`` along ``theta``, with the reference's direction and velocity noise."""
        # the reference's rng.uniform(-a, a) and rng.uniform(-a, a, size=2), computed as numpy computes
        # them (-a + (a - -a) * next_double: the same numbers from the same stream) at a third of the cost;
        # the three doubles in one call: random(3) is random() then random(2), draw for draw
        unit = self.np_random.random(3).tolist()
        low = -body.rand
        theta = (1 + (low + (body.rand - low) * unit[0])) * theta
        spread = body.rand * _norm(body.vx, body.vy)
        low = -spread
        rate = float(power) * body.power_rate
        ax = _clip(rate * float(np.cos(theta)) + (low + (spread - low) * unit[1]), -body.accel_max, body.accel_max)
        ay = _clip(rate * float(np.sin(theta)) + (low + (spread - low) * unit[2]), -body.accel_max, body.accel_max)
        body.vx = _clip(body.vx + ax, -body.speed_max, body.speed_max)
        body.vy = _clip(body.vy + ay, -body.speed_max, body.speed_max)

    def _kick_power(self) -> float:
        """The kick's efficiency: 1 less a quarter per half turn off the facing and per 1.6 of distance."""
        p, b = self._player, self._ball
        off = abs(_wrap(p.angle_to(b.x, b.y) - p.orientation))
        return 1 - 0.25 * off / np.pi - 0.25 * p.distance(b) / KICKABLE

    def _kick_to(self, tx: float, ty: float) -> None:
        """The player's kick-to rule (also used, aimed at the goal, by both shots)."""
        p, b = self._player, self._ball
        if not p.distance(b) <= KICKABLE:
            # go to the ball: turn towards it unless facing it (within pi/8), else dash with power 10
            theta = p.angle_to(b.x, b.y)
            if not abs(_wrap(p.orientation - theta)) < np.pi / 8:
                turn = _wrap(theta - p.orientation) / (1 + INERTIA_MOMENT * _norm(p.vx, p.vy))
                p.orientation = p.orientation + turn
            else:
                self._accelerate(p, _clip(10.0, MINPOWER, MAXPOWER), p.orientation)
            return
        ax = (1 - BALL_DECAY) * (tx - p.x) - b.vx
        ay = (1 - BALL_DECAY) * (ty - p.y) - b.vy
        power = _norm(ax, ay) / (self._kick_power() * BALL_POWER_RATE)
        direction = float(np.arctan2(ay, ax)) - p.orientation  # relative to the player's facing
        power = _clip(power, MINPOWER, MAXPOWER) * self._kick_power()
        self._accelerate(b, power, p.orientation + direction)

    def _move_keeper(self) -> None:
        k, b = self._keeper, self._ball
        end_x, end_y = b.x + b.vx / (1 - BALL_DECAY), b.y + b.vy / (1 - BALL_DECAY)  # where the ball stops
        dx, dy = end_x - b.x, end_y - b.y
        slope = dy / dx if dx != 0.0 else 0
        intercept = b.y - slope * b.x
        goal_y = slope * PITCH_LENGTH / 2 + intercept
        if end_x > PITCH_LENGTH / 2 and -GOAL_WIDTH / 2 - CATCHABLE <= goal_y <= GOAL_WIDTH / 2 + CATCHABLE \
                and slope != 0:
            # intercept: the foot of the perpendicular from the keeper onto the ball's path
            normal = -1 / slope
            normal_intercept = k.y - normal * k.x
            tx = (normal_intercept - intercept) / (slope - normal)
            ty = slope * tx + intercept
            self._accelerate(k, 20, k.angle_to(tx, ty))
            k.orientation = k.angle_to(tx, ty)
        else:
            k.orientation = k.angle_to(end_x, end_y)
            self._accelerate(k, 8, k.angle_to(end_x, end_y))

    def _substep(self, kind: int, param: np.ndarray) -> str | None:
        """One sub-step in the reference's order; returns the outcome if the episode ended."""
        if kind == KICK_TO:
            # quirk 1: the reference hands kick_to its first parameter only, a scalar that numpy
            # broadcasts against the player's position: the target is (x, x) and y is unused
            self._kick_to(float(param[0]), float(param[0]))
        else:
            self._kick_to(PITCH_LENGTH / 2 + BALL_SIZE, _clip(float(param[0]), -GOAL_WIDTH / 2, GOAL_WIDTH / 2))
        self._move_keeper()
        bodies = (self._player, self._keeper, self._ball)
        for body in bodies:
            body.x += body.vx
            body.y += body.vy
            body.vx *= body.decay
            body.vy *= body.decay
        for i, first in enumerate(bodies):
            for second in bodies[i + 1:]:
                if first.distance(second) < first.size + second.size:
                    overlap = (first.size + second.size - first.distance(second)) / 2
                    towards_second = first.angle_to(second.x, second.y)
                    towards_first = second.angle_to(first.x, first.y)
                    first.x += overlap * float(np.cos(towards_first))
                    first.y += overlap * float(np.sin(towards_first))
                    second.x += overlap * float(np.cos(towards_second))
                    second.y += overlap * float(np.sin(towards_second))
                    first.vx, first.vy, second.vx, second.vy = -first.vx, -first.vy, -second.vx, -second.vy
        b = self._ball
        if PITCH_LENGTH / 2 <= b.x <= PITCH_LENGTH / 2 + GOAL_DEPTH and -GOAL_WIDTH / 2 <= b.y <= GOAL_WIDTH / 2:
            return "goal"
        caught = self.np_random.random() <= CATCH_PROBABILITY and self._keeper.distance(b) < CATCHABLE
        if caught:
            return "caught"
        if not (0 <= b.x <= PITCH_LENGTH / 2 and -PITCH_WIDTH / 2 <= b.y <= PITCH_WIDTH / 2):
            return "out"
        return None

    def _goal_distance(self) -> float:
        """The ball's distance to the goal mouth (the reference's goal_distance, quirk 13 included)."""
        x, y = self._ball.x, self._ball.y
        half = GOAL_WIDTH / 2
        if x < PITCH_LENGTH / 2:
            if y < -half:
                return _norm(x - PITCH_LENGTH / 2, y + half)
            if y > half:
                return _norm(x - PITCH_LENGTH / 2, y - half)
            return PITCH_LENGTH / 2 - x
        if y < -half:
            return half - y
        if y > half:
            return y - half
        return 0.0


def register_goal() -> None:
    """Register ``"torchparam/Goal-v0"`` with Gymnasium (safe to call more than once).

    The environment ends its episodes itself at the 100th macro step, so no ``TimeLimit`` is added.
    """
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(id=ENV_ID, entry_point="torchparam.envs.goal:GoalEnv", max_episode_steps=None)
