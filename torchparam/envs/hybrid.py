"""gym-hybrid's Moving-v0 and Sliding-v0 as Gymnasium envs: stop inside a target with accelerate, turn, brake.

A port of gym-hybrid (Thomas Hirtz; repository ``thomashirtz/gym-hybrid``, files
``gym_hybrid/environments.py`` and ``gym_hybrid/agents.py``, at commit ``2256181``, whose vector
addition is the one fixed in ``b5f12e3``). The constants, rules, update order and order of random
draws are the reference's; the code is written anew. The reference's README names Xiong et al.
(2018, P-DQN) and Fan et al. (2019, H-PPO) as papers that describe the task. See docs/HYBRID.md.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from torchparam.checks import integer, number

# --------------------------------------------------------------------------------------------
# Constants (the reference's constructor defaults and BaseEnv attributes). The field is the
# square [-1, 1]^2; one step lasts DELTA_T, and every action is followed by one move.
# --------------------------------------------------------------------------------------------
FIELD_SIZE = 1.0  # half the side of the field: leaving |x| <= 1, |y| <= 1 ends the episode
TARGET_RADIUS = 0.1
TARGET_LIMIT = FIELD_SIZE - TARGET_RADIUS  # target centres are drawn in [-0.9, 0.9]^2
MAX_TURN = math.pi / 2  # the turn of parameter 1 (radians)
MAX_ACCELERATION = 0.5  # the speed added by parameter 1
DELTA_T = 0.005  # a move covers DELTA_T * speed
MAX_STEP = 200  # the reference ends the episode once its counter exceeds this: at the 201st step
PENALTY = 0.001  # taken from every step's reward
BREAK_VALUE = 0.1  # the speed one brake removes (the reference spells it "break")

ACCELERATE, TURN, BREAK = 0, 1, 2
ACTION_NAMES = ("accelerate", "turn", "break")
#: The shared parameter box: [acceleration in [0, 1], turn in [-1, 1]] (the reference's parameters_min / max).
PARAM_LOW = np.array([0.0, -1.0], np.float32)
PARAM_HIGH = np.array([1.0, 1.0], np.float32)

OBS_DIM = 10
OBS_NAMES = ("x", "y", "speed", "cos_theta", "sin_theta", "target_x", "target_y", "distance", "in_target",
             "step_fraction")

MOVING_ID = "torchparam/Moving-v0"
SLIDING_ID = "torchparam/Sliding-v0"


def _clip(value: float, low: float, high: float) -> float:
    """The reference's ``max(min(value, high), low)`` (NaN would pass through; step rejects it first)."""
    return max(min(value, high), low)


class HybridEnv(gymnasium.Env):
    """The common part of Moving and Sliding: the field, the target, the actions' parameters, rewards and ends.

    Subclasses say how an acceleration and a brake change the velocity and along which angle
    the agent moves (:meth:`_accelerate`, :meth:`_brake`, :meth:`_motion_angle`).

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (a plain numpy drawing of the field, 200 px a unit).
        max_turn: radians turned by a turn with parameter 1 (the reference's ``max_turn``, pi / 2).
        max_acceleration: speed added by an acceleration with parameter 1 (0.5).
        delta_t: duration of a step; a move covers ``delta_t * speed`` (0.005).
        max_step: the episode is cut at step ``max_step + 1`` (200: at the 201st step).
        penalty: taken from every step's reward (0.001).
        break_value: speed removed by a brake; a speed below it becomes 0 (0.1).

    Raises:
        ValueError: an argument that cannot work; the message names it, what was expected and what came.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, render_mode: str | None = None, *, max_turn: float = MAX_TURN,
                 max_acceleration: float = MAX_ACCELERATION, delta_t: float = DELTA_T, max_step: int = MAX_STEP,
                 penalty: float = PENALTY, break_value: float = BREAK_VALUE):
        name = type(self).__name__
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"{name}.render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.max_turn = number(f"{name}.max_turn", max_turn, gt=0)
        self.max_acceleration = number(f"{name}.max_acceleration", max_acceleration, gt=0)
        self.delta_t = number(f"{name}.delta_t", delta_t, gt=0)
        self.max_step = integer(f"{name}.max_step", max_step, ge=1)
        self.penalty = number(f"{name}.penalty", penalty, ge=0)
        self.break_value = number(f"{name}.break_value", break_value, gt=0)
        self.action_space = spaces.Tuple((spaces.Discrete(3), spaces.Box(PARAM_LOW, PARAM_HIGH, dtype=np.float32)))
        # The reference declares Box(low=ones, high=-ones), an empty box. These are bounds every
        # observation keeps: speed (hence position at the step that leaves the field, and distance)
        # has no cap, the final step fraction is (max_step + 1) / max_step.
        inf = math.inf
        low = np.array([-inf, -inf, 0.0, -1.0, -1.0, -TARGET_LIMIT, -TARGET_LIMIT, 0.0, 0.0, 0.0])
        high = np.array([inf, inf, inf, 1.0, 1.0, TARGET_LIMIT, TARGET_LIMIT, inf, 1.0,
                         (self.max_step + 1) / self.max_step])
        self.observation_space = spaces.Box(low, high, (OBS_DIM,), np.float64)
        # the agent (x, y, heading theta, speed) and the target; placeholders until the first reset
        self._x = self._y = self._theta = self._speed = 0.0
        self._target_x = self._target_y = 0.0
        self._steps = 0
        self._reset_motion()
        self._started = False

    # ---- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Draw the target's centre, then the agent's position and heading; the agent starts at rest.

        Two calls of ``self.np_random.uniform``, as the reference: ``([-0.9, -0.9, 0.1], [0.9, 0.9, 0.1])``
        (the third value is the radius, always 0.1, and is not used), then
        ``([-1, -1, 0], [1, 1, 2 pi])`` for x, y and theta.

        Args:
            seed: seeds ``self.np_random`` (the source of all randomness).
            options: unused.

        Returns:
            The observation and ``{"steps": 0, "outcome": None}``.
        """
        super().reset(seed=seed)
        target = self.np_random.uniform([-TARGET_LIMIT, -TARGET_LIMIT, TARGET_RADIUS],
                                        [TARGET_LIMIT, TARGET_LIMIT, TARGET_RADIUS])
        agent = self.np_random.uniform([-FIELD_SIZE, -FIELD_SIZE, 0.0], [FIELD_SIZE, FIELD_SIZE, 2 * math.pi])
        self._target_x, self._target_y = float(target[0]), float(target[1])
        self._x, self._y, self._theta = float(agent[0]), float(agent[1]), float(agent[2])
        self._speed = 0.0
        self._reset_motion()
        self._steps = 0
        self._started = True
        return self._obs(), {"steps": 0, "outcome": None}

    def step(self, action):
        """Act, move once, then check the end.

        Args:
            action: ``(k, params)`` with ``k`` in {0: accelerate, 1: turn, 2: break} and ``params`` the
                shared ``[acceleration, turn]``; only ``params[k]`` is read (clipped to [0, 1] or
                [-1, 1]). As in the reference, ``params`` may also hold the chosen action's value
                alone, or nothing for a brake.

        Returns:
            ``(obs, reward, terminated, truncated, info)``; ``info`` holds ``steps`` and ``outcome``
            (``"goal"``, ``"out"``, ``"time_limit"`` or ``None``).

        Raises:
            ValueError: a malformed action (``k`` outside {0, 1, 2}, a parameter missing or NaN).
            RuntimeError: ``step`` before ``reset``.
        """
        if not self._started:
            raise RuntimeError(f"{type(self).__name__}.step: call reset() first")
        kind, value = self._parse_action(action)
        last_distance = self._distance()
        self._steps += 1
        if kind == TURN:
            self._theta = (self._theta + self.max_turn * _clip(value, -1.0, 1.0)) % (2 * math.pi)
        elif kind == ACCELERATE:
            self._accelerate(self.max_acceleration * _clip(value, 0.0, 1.0))
        else:
            self._brake()
        angle = self._motion_angle()
        self._x += self.delta_t * self._speed * math.cos(angle)
        self._y += self.delta_t * self._speed * math.sin(angle)

        distance = self._distance()
        terminated = truncated = False
        if distance < TARGET_RADIUS and self._speed == 0:  # stopped inside: exactly zero speed
            reward, terminated, outcome = last_distance - distance - self.penalty + 1.0, True, "goal"
        elif abs(self._x) > FIELD_SIZE or abs(self._y) > FIELD_SIZE:
            reward, terminated, outcome = -1.0, True, "out"
        elif self._steps > self.max_step:
            reward, truncated, outcome = -1.0, True, "time_limit"
        else:
            reward, outcome = last_distance - distance - self.penalty, None
        return self._obs(), float(reward), terminated, truncated, {"steps": self._steps, "outcome": outcome}

    def render(self):
        """Draw the field as a ``[400, 400, 3]`` uint8 image (``render_mode="rgb_array"``); y points up."""
        if self.render_mode != "rgb_array" or not self._started:
            return None
        size, unit = 400, 200.0
        cols, rows = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
        fx, fy = cols / unit - FIELD_SIZE, FIELD_SIZE - rows / unit  # pixel centres in field units
        image = np.full((size, size, 3), 255, np.uint8)
        image[(fx - self._target_x) ** 2 + (fy - self._target_y) ** 2 <= TARGET_RADIUS ** 2] = (255, 128, 128)
        image[(fx - self._x) ** 2 + (fy - self._y) ** 2 <= 0.05 ** 2] = (25, 76, 230)
        for t in np.linspace(0.0, 0.1, 40):  # the heading: a short black line
            col = int((self._x + t * math.cos(self._theta) + FIELD_SIZE) * unit)
            row = int((FIELD_SIZE - self._y - t * math.sin(self._theta)) * unit)
            if 0 <= col < size and 0 <= row < size:
                image[row, col] = 0
        return image

    # ---- parts the two envs differ in ----------------------------------------------------------
    def _reset_motion(self) -> None:
        """Reset whatever else describes the motion (Sliding's velocity angle)."""

    def _accelerate(self, value: float) -> None:
        raise NotImplementedError

    def _brake(self) -> None:
        raise NotImplementedError

    def _motion_angle(self) -> float:
        raise NotImplementedError

    def _brake_speed(self) -> None:
        self._speed = 0.0 if self._speed < self.break_value else self._speed - self.break_value

    # ---- helpers ---------------------------------------------------------------------------
    def _distance(self) -> float:
        # squares by ** (C pow), as the reference: pow(d, 2) and d * d differ in rare last bits
        return math.sqrt((self._x - self._target_x) ** 2 + (self._y - self._target_y) ** 2)

    def _obs(self) -> np.ndarray:
        distance = self._distance()
        return np.array([self._x, self._y, self._speed, math.cos(self._theta), math.sin(self._theta),
                         self._target_x, self._target_y, distance, 1.0 if distance <= TARGET_RADIUS else 0.0,
                         self._steps / self.max_step], dtype=np.float64)

    def _parse_action(self, action) -> tuple[int, float]:
        """``(k, the value of params[k])``; a brake has no value (0.0)."""
        try:
            kind, params = action
            kind_int = int(kind)
            if kind_int != kind or not 0 <= kind_int < 3:
                raise ValueError
            values = np.asarray(params, dtype=np.float64).reshape(-1)
            if kind_int == BREAK:
                if values.size > 2:
                    raise ValueError
                return kind_int, 0.0
            if values.size == 2:
                value = float(values[kind_int])
            elif values.size == 1:  # the reference's short form: the chosen action's value alone
                value = float(values[0])
            else:
                raise ValueError
            if math.isnan(value):
                raise ValueError
        except (TypeError, ValueError, IndexError):
            raise ValueError(
                f"{type(self).__name__}.step: action must be (k, [acceleration, turn]) with k in {{0: accelerate, "
                f"1: turn, 2: break}} and the chosen action's parameter not NaN, got {action!r}"
            ) from None
        return kind_int, value


class MovingEnv(HybridEnv):
    """gym-hybrid's Moving-v0: the agent moves along its heading; turning turns the velocity with it.

    A port of gym-hybrid (``thomashirtz/gym-hybrid``, ``gym_hybrid/environments.py`` and
    ``agents.py``: ``MovingEnv``, ``MovingAgent``). The field is [-1, 1]^2, the target a disc of
    radius 0.1 centred in [-0.9, 0.9]^2; the agent starts anywhere in the field at rest with a
    uniform heading. Each step one action, then one move of ``delta_t * speed`` along the heading:

    - accelerate(a), a in [0, 1]: speed += 0.5 a (no cap, no friction);
    - turn(t), t in [-1, 1]: heading += (pi / 2) t, modulo 2 pi;
    - break: speed -= 0.1, or 0 if below 0.1.

    Reward: last distance - distance - 0.001; stopping (speed exactly 0) inside the target adds 1
    and terminates; leaving the field pays -1 and terminates; the 201st step pays -1 and is
    truncated. Observations (float64): x, y, speed, cos and sin of the heading, the target's x
    and y, the distance, 1.0 inside the target (distance <= 0.1), step / 200. The quirks kept
    from the reference are listed in docs/HYBRID.md.

    >>> env = MovingEnv()
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (10,)
    >>> obs, reward, terminated, truncated, info = env.step((0, np.array([1.0, 0.0], np.float32)))
    >>> float(obs[2]), info
    (0.5, {'steps': 1, 'outcome': None})
    """

    def _accelerate(self, value: float) -> None:
        self._speed += value

    def _brake(self) -> None:
        self._brake_speed()

    def _motion_angle(self) -> float:
        return self._theta


class SlidingEnv(HybridEnv):
    """gym-hybrid's Sliding-v0: Moving with inertia; an acceleration adds a vector along the heading.

    A port of gym-hybrid (``thomashirtz/gym-hybrid``, ``gym_hybrid/environments.py`` and
    ``agents.py``: ``SlidingEnv``, ``SlidingAgent``). As :class:`MovingEnv`, except that the
    velocity has its own angle phi, which turning leaves alone: accelerate(a) adds the vector
    (0.5 a along the heading theta) to the velocity (speed along phi), the polar sum

        speed' = sqrt(a^2 + v^2 + 2 a v cos(phi - theta)),
        phi' = theta + atan2(v sin(phi - theta), a + v cos(phi - theta));

    a brake lowers the speed along phi, and sets phi = theta when the speed reaches 0; the agent
    moves along phi. phi is not observed.

    >>> env = SlidingEnv()
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step((0, np.array([0.5, 0.0], np.float32)))
    >>> float(obs[2])
    0.25
    """

    _phi: float  # the velocity's angle

    def _reset_motion(self) -> None:
        # The reference sets phi to 0 once, at construction, and never resets it. That is not
        # observable: at rest the agent does not move, and the first acceleration from rest sets
        # phi = theta whatever phi was. Resetting it makes every episode the reference's first.
        self._phi = 0.0

    def _accelerate(self, value: float) -> None:
        v, between = self._speed, self._phi - self._theta
        speed = math.sqrt(value ** 2 + v ** 2 + 2 * value * v * math.cos(between))
        # numpy's arctan2, as the reference: it and math.atan2 differ in the last bit of some results
        self._phi = self._theta + float(np.arctan2(v * math.sin(between), value + v * math.cos(between)))
        self._speed = speed

    def _brake(self) -> None:
        self._brake_speed()
        if self._speed == 0:
            self._phi = self._theta

    def _motion_angle(self) -> float:
        return self._phi
