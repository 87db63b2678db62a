"""The Gymnasium adapter: supported spaces, same-step autoreset, seeding, and Platform against its reference."""

import math

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces
from hydra import compose, initialize_config_dir

import torchparam.run  # noqa: F401  (registers the schemas and resolvers)
from torchparam.app import run_experiment
from torchparam.envs.gym_adapter import ActionLayout, GymAdapter, ObservationLayout, ScaledParams, platform
from torchparam.envs.platform import BatchedPlatform
from torchparam.errors import ConfigError
from torchparam.spaces import ParamAction

CONF = str(__import__("pathlib").Path(__file__).resolve().parents[1] / "conf")


class Counter(gymnasium.Env):
    """Observation = steps so far; terminates after ``end`` steps; records the actions it receives."""

    received: list = []

    def __init__(self, end=3, action_space=None):
        self.end = end
        self.observation_space = spaces.Box(0.0, 100.0, (1,), np.float32)
        self.action_space = action_space or spaces.Tuple(
            (spaces.Discrete(2), spaces.Tuple((spaces.Box(-1.0, 1.0, (1,), np.float32),
                                               spaces.Box(0.0, 10.0, (2,), np.float32)))))
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0], np.float32), {}

    def step(self, action):
        Counter.received.append(action)
        self.t += 1
        reward = float(self.np_random.uniform())
        return np.array([float(self.t)], np.float32), reward, self.t >= self.end, False, {}


gymnasium.register("test/Counter-v0", entry_point=Counter)
gymnasium.register("test/CounterOneOf-v0", entry_point=lambda **kw: Counter(
    action_space=spaces.OneOf((spaces.Box(-1.0, 1.0, (1,), np.float32), spaces.Box(0.0, 10.0, (2,), np.float32))),
    **kw))


def act(kind, param):
    return ParamAction(torch.tensor(kind), torch.tensor(param, dtype=torch.float32))


# --------------------------------------------------------------------------------------------
# spaces
# --------------------------------------------------------------------------------------------
def test_supported_action_spaces_become_padded_param_spaces():
    layout = ActionLayout(Counter().action_space)
    assert layout.kind == "tuple" and layout.sizes == [1, 2]
    assert layout.param_space.low.tolist() == [[-1.0, -1.0], [0.0, 0.0]]  # a1 pads its second slot with [-1, 1]
    assert layout.param_space.high.tolist() == [[1.0, 1.0], [10.0, 10.0]]
    shared = ActionLayout(spaces.Tuple((spaces.Discrete(3), spaces.Box(0.0, 2.0, (2,)))))
    assert shared.kind == "shared" and shared.param_space.num_actions == 3 and shared.param_space.num_params == 2
    assert ActionLayout(spaces.OneOf((spaces.Box(0, 1, (1,)), spaces.Box(0, 1, (3,))))).param_space.num_params == 3


@pytest.mark.parametrize("space", [
    spaces.Discrete(3),
    spaces.Box(-1, 1, (2,)),
    spaces.Tuple((spaces.Discrete(2), spaces.Tuple((spaces.Box(0, 1, (1,)),)))),
    spaces.Tuple((spaces.Discrete(2), spaces.Discrete(3))),
    spaces.OneOf((spaces.Discrete(2), spaces.Box(0, 1, (1,)))),
    spaces.Tuple((spaces.Discrete(1), spaces.Tuple((spaces.Box(0, 1, (2, 2)),)))),
    spaces.Tuple((spaces.Discrete(1), spaces.Tuple((spaces.Box(0, np.inf, (1,)),)))),
])
def test_unsupported_action_spaces_raise_naming_the_space(space):
    with pytest.raises(ValueError) as err:
        ActionLayout(space)
    assert "env=gym" in str(err.value) and str(space) in str(err.value)


def test_unsupported_observation_space_raises_naming_it():
    with pytest.raises(ValueError, match=r"unsupported observation space Sequence\(Discrete\(2\)"):
        ObservationLayout(spaces.Sequence(spaces.Discrete(2)))
    onehot = ObservationLayout(spaces.Discrete(4))
    assert onehot(np.array([2, 0]), 2).tolist() == [[0, 0, 1, 0], [1, 0, 0, 0]]
    mixed = ObservationLayout(spaces.Dict({"a": spaces.Discrete(2), "b": spaces.Box(0, 1, (2,))}))
    assert mixed.dim == 4


def test_env_with_an_unsupported_action_space_fails_naming_it():
    with pytest.raises(ValueError, match=r"unsupported action space Discrete\(2\)"):
        GymAdapter(1, id="CartPole-v1")
    with pytest.raises(ValueError, match="env.id must be a registered Gymnasium environment id"):
        GymAdapter(1, id="NoSuchEnv-v9")


@pytest.mark.parametrize("env_id, make_kwargs, message", [
    # a keyword the environment does not take escaped as a TypeError from Hydra's instantiate, exit code 1
    ("torchparam/Platform-v0", {"scale": 2}, "env.make_kwargs.scale: torchparam/Platform-v0 refused its keyword "
                                             "arguments {'scale': 2}: PlatformEnv.__init__() got an unexpected"),
    # a bad value was named after the environment's class, not the config key
    ("torchparam/Goal-v0", {"max_steps": 0}, "env.make_kwargs.max_steps: torchparam/Goal-v0 refused its keyword "
                                             "arguments {'max_steps': 0}: GoalEnv: max_steps must be a positive"),
])
def test_a_keyword_the_environment_refuses_is_named_as_its_config_key(env_id, make_kwargs, message):
    with pytest.raises(ConfigError) as info:
        GymAdapter(1, id=env_id, make_kwargs=make_kwargs)
    assert str(info.value).startswith(message), str(info.value)


def test_the_chosen_action_gets_its_parameters_and_the_others_valid_fillers():
    for env_id in ("test/Counter-v0", "test/CounterOneOf-v0"):
        Counter.received = []
        env = GymAdapter(2, id=env_id, seed=0)
        env.reset()
        env.step(act([0, 1], [[0.5, 7.0], [3.0, 4.0]]))
        first, second = Counter.received
        k0, p0 = first
        k1, p1 = second
        assert int(k0) == 0 and int(k1) == 1
        if env_id == "test/Counter-v0":
            assert p0[0].tolist() == [0.5] and p1[1].tolist() == [3.0, 4.0]
            assert env.vec.single_action_space.contains(first) and env.vec.single_action_space.contains(second)
        else:
            assert p0.tolist() == [0.5] and p1.tolist() == [3.0, 4.0]


def test_rescaled_parameters_map_minus_one_and_one_onto_the_box():
    Counter.received = []
    env = GymAdapter(2, id="test/Counter-v0", seed=0, rescale=True)
    assert env.space.low.tolist() == [[-1.0, -1.0], [-1.0, -1.0]]
    env.reset()
    env.step(act([1, 1], [[-1.0, 1.0], [0.0, 0.5]]))
    assert Counter.received[0][1][1].tolist() == [0.0, 10.0] and Counter.received[1][1][1].tolist() == [5.0, 7.5]
    wrapped = ScaledParams(BatchedPlatform(1))
    native = wrapped.native(torch.tensor([0, 1, 2]), torch.tensor([[1.0], [-1.0], [0.0]]))
    assert native.tolist() == [[30.0], [0.0], [215.0]]


# --------------------------------------------------------------------------------------------
# the step: same-step autoreset, time limits, episodes, seeds
# --------------------------------------------------------------------------------------------
def test_next_obs_is_the_final_observation_and_obs_the_reset_one():
    env = GymAdapter(2, id="test/Counter-v0", seed=0)
    assert env.reset().tolist() == [[0.0], [0.0]]
    a = act([0, 0], [[0.0, 0.0], [0.0, 0.0]])
    for t in (1, 2):
        r = env.step(a)
        assert r.obs.tolist() == [[t], [t]] and torch.equal(r.obs, r.next_obs) and not r.terminated.any()
    r = env.step(a)
    assert r.terminated.all() and not r.truncated.any()
    assert r.next_obs.tolist() == [[3.0], [3.0]] and r.obs.tolist() == [[0.0], [0.0]]
    assert torch.isfinite(r.info["episode_return"]).all() and r.info["episode_length"].tolist() == [3, 3]
    r = env.step(a)
    assert r.obs.tolist() == [[1.0], [1.0]] and r.info["episode_return"].isnan().all()


def test_last_info_keeps_the_tasks_own_info_and_the_final_infos_of_ended_copies():
    from torchparam.envs.goal import register_goal

    register_goal()
    env = GymAdapter(2, id="torchparam/Goal-v0", seed=0)
    env.reset()
    assert env.last_info["macro_steps"].tolist() == [0, 0]
    shot = act([1, 0], [[0.0, 0.0], [10.0, 0.0]])  # copy 0 shoots from the kick-off, copy 1 dribbles
    for _ in range(100):
        r = env.step(shot)
        ended = (r.terminated | r.truncated).numpy()
        if ended[0]:
            break
    final = env.last_info["final_info"]
    assert final["_outcome"].tolist() == ended.tolist()  # Gymnasium's mask: whose final info is there
    assert final["outcome"][0] in ("goal", "caught", "out", "time_limit")
    assert env.last_info["macro_steps"][0] == 0  # copy 0's new episode, reset in the same step


def test_a_time_limit_truncates_with_the_true_final_observation():
    env = GymAdapter(1, id="test/Counter-v0", seed=0, max_episode_steps=2)
    env.reset()
    a = act([1], [[0.0, 1.0]])
    env.step(a)
    r = env.step(a)
    assert r.truncated.item() and not r.terminated.item()
    assert r.next_obs.item() == 2.0 and r.obs.item() == 0.0


def test_episode_returns_add_up_the_rewards():
    env = GymAdapter(3, id="test/Counter-v0", seed=4)
    env.reset()
    total = torch.zeros(3)
    for _ in range(3):
        r = env.step(act([0, 1, 0], [[0.0, 0.0]] * 3))
        total += r.reward
    assert torch.allclose(r.info["episode_return"], total)
    # the second episode counts from zero: its return and length are its own, not the sum of both
    second = [env.step(act([0, 1, 0], [[0.0, 0.0]] * 3)) for _ in range(3)]
    assert torch.allclose(second[-1].info["episode_return"], sum(r.reward for r in second))
    assert second[-1].info["episode_length"].tolist() == [3, 3, 3]


def test_seeds_reproduce_and_differ():
    def rewards(seed, generator_seed=0):
        env = GymAdapter(2, id="test/Counter-v0", seed=seed)
        env.reset(torch.Generator().manual_seed(generator_seed))
        return torch.stack([env.step(act([0, 0], [[0.0, 0.0]] * 2)).reward for _ in range(5)])

    assert torch.equal(rewards(3), rewards(3)) and not torch.equal(rewards(3), rewards(4))
    assert torch.equal(rewards(None, 1), rewards(None, 1)) and not torch.equal(rewards(None, 1), rewards(None, 2))
    both = rewards(3)
    assert not torch.equal(both[:, 0], both[:, 1])
    assert torch.equal(both[:, 1], rewards(4)[:, 0])  # copy i is seeded with seed + i


@pytest.mark.parametrize("kwargs, message", [
    ({"vectorization": "gpu"}, "env.vectorization must be one of ['sync', 'async'], got 'gpu'"),
    ({"max_episode_steps": 0}, "env.max_episode_steps must be null or a positive integer, got 0"),
    ({"max_episode_steps": 2.5}, "env.max_episode_steps must be null or a positive integer, got 2.5"),
    ({"max_episode_steps": True}, "env.max_episode_steps must be null or a positive integer, got True"),
    ({"seed": 1.5}, "env.seed must be null or an integer >= 0, got 1.5"),
    ({"seed": -1}, "env.seed must be null or an integer >= 0, got -1"),
    ({"rescale": "yes"}, "env.rescale must be true or false, got 'yes'"),
    ({"id": ""}, "env.id must be a Gymnasium environment id (a non-empty string), got ''"),
    ({"id": 3}, "env.id must be a Gymnasium environment id (a non-empty string), got 3"),
    ({"make_kwargs": [1, 2]}, "env.make_kwargs must be null or a mapping of keyword arguments, got [1, 2]"),
    ({"id": "NoSuchEnv-v9"}, "env.id must be a registered Gymnasium environment id, got 'NoSuchEnv-v9'"),
])
def test_bad_options_raise_naming_the_key(kwargs, message):
    with pytest.raises(ConfigError) as err:
        GymAdapter(1, **{"id": "test/Counter-v0", **kwargs})
    assert message in str(err.value)


def test_runs_must_be_a_positive_integer():
    for runs in (0, 1.5, True):
        with pytest.raises(ConfigError, match="runs must be a positive integer"):
            GymAdapter(runs, id="test/Counter-v0")


def test_platform_option_checks_its_arguments():
    for kwargs, message in (({"rescale": 1}, "env.rescale must be true or false, got 1"),
                            ({"max_steps": 0}, "env.max_steps must be a positive integer, got 0"),
                            ({"max_steps": 10.5}, "env.max_steps must be a positive integer, got 10.5"),
                            ({"noise": "off"}, "env.noise must be true or false, got 'off'")):
        with pytest.raises(ConfigError) as err:
            platform(2, **kwargs)
        assert message in str(err.value)


def test_platform_runs_through_the_adapter_in_the_experiment_loop(tmp_path):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=["env=gym", "env.id=torchparam/Platform-v0", "env.rescale=true", "runs=2",
                                           "steps=40", "figure=false", "checkpoint=false", "progress=false"])
    summary = run_experiment(cfg, tmp_path)
    assert summary["metric"] == "episode_return" and summary["episodes"] > 0
    assert 0.0 <= summary["mean_episode_return"] <= 1.0
    d = np.load(tmp_path / "metrics.npz")
    assert d["episode_return"].shape == (2, 40) and d["param"].min() >= -1.0 and d["param"].max() <= 1.0


def test_batched_platform_option_of_the_env_group(tmp_path):
    env = platform(3)
    assert isinstance(env, ScaledParams) and env.space.num_actions == 3
    assert isinstance(platform(3, rescale=False), BatchedPlatform)


# --------------------------------------------------------------------------------------------
# Platform against the reference implementation (gym-platform)
# --------------------------------------------------------------------------------------------
class ReferencePlatform:
    """A transcription of the reference (gym-platform's ``platform_env.py``) kept to its structure:
    entities with 2-D position and velocity vectors, the same update order and collision rules. It is
    an independent check of ``torchparam.envs.platform``, written from the reference, not from our port."""

    DT, GRAVITY, MAX_DX, MAX_DY, MAX_DX_ON = 0.05, 9.8, 100.0, 200.0, 70.0
    MAX_DDX, MAX_DDY = (100.0 - 70.0) / 0.05, 200.0 / 0.05
    SIZE = np.array([20.0, 30.0])
    PLATFORMS = [(np.array([0.0, 0.0]), np.array([250.0, 40.0])), (np.array([475.0, 0.0]), np.array([275.0, 40.0])),
                 (np.array([985.0, 0.0]), np.array([50.0, 40.0]))]
    RIGHT = 1035.0

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def reset(self):
        self.pos, self.vel = np.array([0.0, 40.0]), np.array([0.0, 0.0])
        self.enemies = [[p + s - np.array([self.SIZE[0], 0.0]), -30.0, (p, s)] for p, s in self.PLATFORMS[:2]]
        return self.state()

    def state(self):
        enemy = self.enemies[1] if self.pos[0] > 475.0 else self.enemies[0]
        x = self.pos[0]
        feats = (250, 275, 225, 0, 0) if x < 475 else (275, 50, 235, 475, 0) if x < 985 else (50, 0, 0, 985, 0)
        s = np.array([x, self.vel[0], enemy[0][0], enemy[1], *feats], float)
        return (s + [20, 0, 0, 30, 0, 0, 0, 0, 0]) / [1055, 100, 1035, 60, 275, 275, 235, 1035, 1]

    def on_platforms(self):
        return any(-self.SIZE[0] <= self.pos[0] - p[0] <= s[0] and self.pos[1] - p[1] == s[1]
                   for p, s in self.PLATFORMS)

    def accelerate(self, accel):
        accel = np.clip(accel, (-self.MAX_DDX, -self.MAX_DDY), (self.MAX_DDX, self.MAX_DDY))
        self.vel = self.vel + accel * self.DT
        self.vel[0] -= abs(self.rng.normal(0.0, 0.5 * self.DT))
        self.vel = np.clip(self.vel, (-self.MAX_DX, -self.MAX_DY), (self.MAX_DX, self.MAX_DY))
        self.vel[0] = max(self.vel[0], 0.0)

    def jump_to(self, diffx, dy0):
        time = 2.0 * dy0 / self.GRAVITY + 1.0
        dx0 = np.clip(diffx / time - self.vel[0], -self.MAX_DDX, self.MAX_DY - dy0)
        self.accelerate((np.array([dx0, dy0]) - np.abs(self.rng.normal(0.0, 1.0, 2))) / self.DT)

    def colliding(self, pos, size):
        return bool(((pos - self.SIZE < self.pos) & (self.pos < pos + size)).all())

    def decollide(self, pos, size):
        pre, post = pos - self.SIZE, pos + size
        newx, newy = self.pos
        if self.pos[0] < pos[0]:
            newx = pre[0]
        elif self.pos[0] > post[0] - self.SIZE[0]:
            newx = post[0]
        if self.pos[1] < pos[1]:
            newy = pre[1]
        elif self.pos[1] > post[1] - self.SIZE[1]:
            newy = post[1]
        if newx == self.pos[0] or (newy != self.pos[1] and not abs(self.pos[0] - newx) < abs(self.pos[1] - newy)):
            self.vel[1], self.pos[1] = 0.0, newy
        else:
            self.vel[0], self.pos[0] = 0.0, newx

    def update(self, kind, param):
        if self.on_platforms():
            if kind == 0:
                self.accelerate(np.array([param / self.DT, 0.0]))
            else:
                self.jump_to(param, 35.0 if kind == 1 else 25.0)
        else:
            self.accelerate(np.array([0.0, -self.GRAVITY]))
        if self.on_platforms():
            self.vel[0] = np.clip(self.vel[0], 0.0, self.MAX_DX_ON)
        enemy = self.enemies[1] if self.pos[0] > 475.0 else self.enemies[0]
        self.pos = self.pos + self.vel * self.DT
        self.pos[0] = np.clip(self.pos[0], 0.0, self.RIGHT)
        self.vel[0] *= 0.99
        (left, _), (width, _) = enemy[2]
        right = left + width - self.SIZE[0]
        if not left < enemy[0][0] < right:
            enemy[1] *= -1
        enemy[1] = float(np.clip(enemy[1] + self.rng.normal(0.0, 0.5 * self.DT), -30.0, 30.0))
        enemy[0][0] = np.clip(enemy[0][0] + enemy[1] * self.DT, left, right)
        for p, s in self.PLATFORMS:
            if self.colliding(p, s):
                self.decollide(p, s)
                self.vel[0] = 0.0
        end = self.pos[1] < 40.0 or any(self.colliding(e[0], self.SIZE) for e in self.enemies)
        right = self.pos[0] >= self.RIGHT
        return (self.RIGHT if right else self.pos[0]), end or right

    def step(self, kind, param):
        start, difft = self.pos[0], 1.0
        while True:
            x, terminal = self.update(kind, param)
            if kind == 0:
                difft -= self.DT
                running = difft > 0
            else:
                running = not self.on_platforms()
            if terminal or not running:
                return self.state(), (x - start) / self.RIGHT, terminal


def random_policy(obs, rng):
    kind = int(rng.integers(3))
    return kind, float(rng.uniform(0.0, (30.0, 720.0, 430.0)[kind]))


def batch_policy(scripted):
    """A policy of test_envs_platform (``[N, 9]`` observations to ``(kind [N], dx [N])``) for one observation."""
    def policy(obs, rng):
        kind, dx = scripted(np.asarray(obs)[None])
        return int(kind[0]), float(dx[0])
    return policy


def reference_episodes(policy, episodes, seed, max_steps=200):
    rng, returns, lengths = np.random.default_rng(seed + 1), [], []
    for e in range(episodes):
        env = ReferencePlatform(seed * 1000 + e)
        obs, total = env.reset(), 0.0
        for t in range(1, max_steps + 1):  # noqa: B007  (t is the episode length after the loop)
            obs, reward, terminal = env.step(*policy(obs, rng))
            total += reward
            if terminal:
                break
        returns.append(total)
        lengths.append(t)
    return np.array(returns), np.array(lengths, float)


def adapter_episodes(policy, episodes, seed, max_steps=200):
    env = GymAdapter(episodes, id="torchparam/Platform-v0", seed=seed, make_kwargs={"max_steps": max_steps})
    rng = np.random.default_rng(seed + 1)
    obs = env.reset().numpy()
    returns = np.full(episodes, np.nan)
    lengths = np.zeros(episodes)
    while np.isnan(returns).any():
        choice = [policy(o, rng) for o in obs]
        r = env.step(ParamAction(torch.tensor([k for k, _ in choice]), torch.tensor([[p] for _, p in choice])))
        first = np.isnan(returns) & np.isfinite(r.info["episode_return"].numpy())
        returns[first] = r.info["episode_return"].numpy()[first]
        lengths[first] = r.info["episode_length"].numpy()[first]
        obs = r.obs.numpy()
    return returns, lengths


def assert_agree(ours, ref, what):
    """Two independent sample means agree within 4 standard errors of their difference."""
    se = math.sqrt(ours.var(ddof=1) / len(ours) + ref.var(ddof=1) / len(ref))
    assert abs(ours.mean() - ref.mean()) <= 4 * se + 1e-9, f"{what}: ours {ours.mean():.4f}, reference {ref.mean():.4f}"


@pytest.mark.parametrize("episodes", [40, pytest.param(400, marks=pytest.mark.slow)])
def test_platform_statistics_agree_with_the_reference_implementation(episodes):
    # Three policies, the same number of episodes on both sides (independent numpy noise streams):
    # uniform random actions; the scripted policy of test_envs_platform (reaches the goal, with noisy
    # episode lengths); and its short-leap variant, whose landing on the corner of platform 2 depends on
    # the noise (with max_steps = 8 a landing shows as a truncated 8-step episode). Means of returns and
    # lengths agree within 4 standard errors of their difference.
    from test_envs_platform import scripted_policy, short_leap_policy

    cases = [(random_policy, 200), (batch_policy(scripted_policy), 200), (batch_policy(short_leap_policy), 8)]
    for policy, max_steps in cases:
        ref_returns, ref_lengths = reference_episodes(policy, episodes, seed=0, max_steps=max_steps)
        our_returns, our_lengths = adapter_episodes(policy, episodes, seed=7, max_steps=max_steps)
        assert_agree(our_returns, ref_returns, f"{policy.__name__} return")
        assert_agree(our_lengths, ref_lengths, f"{policy.__name__} length")
    # the short leap's outcome is uncertain on both sides, so the comparison above tests the noise itself
    for side, lengths in (("reference", ref_lengths), ("ours", our_lengths)):
        landed = (lengths == 8).mean()
        assert 0.0 < landed < 0.5, f"{side}: {landed}"
