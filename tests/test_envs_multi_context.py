"""The multi-context engagement task: contexts, their schedules, observations, and the command line."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchparam.envs.engagement import EngagementTask
from torchparam.envs.multi_context import MultiContextEngagement, default_tuples
from torchparam.spaces import ParamAction

ROOT = Path(__file__).resolve().parents[1]


def random_actions(env, steps, seed=0):
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(steps):
        a = torch.randint(env.space.num_actions, (env.runs,), generator=g)
        out.append(ParamAction(a, torch.rand(env.runs, 1, generator=g) * 200 - 100))
    return out


@pytest.mark.parametrize("reward", ["paper", "code"])
def test_one_context_is_the_single_state_engagement_task(reward):
    alternate = [("a2", -50.0), ("a6", 50.0)]
    multi = MultiContextEngagement(5, contexts=1, alternate=[alternate], switch_period=30, reward=reward)
    single = EngagementTask(5, alternate=alternate, switch_period=30, reward=reward)
    multi.reset(), single.reset()
    for action in random_actions(single, 100):
        a, b = multi.step(action), single.step(action)
        assert torch.equal(a.reward, b.reward) and torch.equal(a.info["engagement"], b.info["engagement"])


def test_cycle_mode_hands_over_every_context_period_steps():
    env = MultiContextEngagement(2, contexts=3, context_period=4)
    obs = env.reset()
    seen = []
    for action in random_actions(env, 24):
        seen.append(int(obs.argmax(1)[0]))
        result = env.step(action)
        assert torch.equal(result.info["context"], torch.full((2,), seen[-1]))
        obs = result.obs
    assert seen == [(t // 4) % 3 for t in range(24)]


def test_random_mode_changes_context_with_the_configured_probability():
    # 2000 runs x 30 steps = 60000 chances at p = 0.1: sd of the rate is about 0.0012; tolerance 0.006
    env = MultiContextEngagement(2000, contexts=4, context_mode="random", context_prob=0.1)
    g = torch.Generator().manual_seed(3)
    env.reset(g)
    changes, before = 0, env.context.clone()
    for action in random_actions(env, 30):
        env.step(action, g)
        changes += int((env.context != before).sum())
        before = env.context.clone()
    assert abs(changes / 60000 - 0.1) < 0.006
    first = MultiContextEngagement(2000, contexts=4, context_mode="random").reset(torch.Generator().manual_seed(0))
    counts = first.sum(0)  # the first context is uniform
    assert bool((counts > 400).all()), counts


def test_each_context_follows_its_own_staggered_schedule():
    tuples = [[("a1", 10.0), ("a2", 20.0)], [("a3", 30.0), ("a4", 40.0)]]
    env = MultiContextEngagement(1, contexts=2, context_period=1, switch_period=10, alternate=tuples)
    env.reset()
    for t, action in enumerate(random_actions(env, 40)):
        info = env.step(action).info
        s = t % 2
        phase = ((t + s * 5) // 10) % 2  # context 1 is shifted by switch_period / S = 5 steps
        a, p = tuples[s][phase]
        assert int(info["context_action"]) == int(a[1:]) - 1 and float(info["context_param"]) == p


def test_only_the_context_facing_the_robot_changes_its_engagement():
    env = MultiContextEngagement(3, contexts=3, context_period=5)
    env.reset()
    for action in random_actions(env, 30):
        before = env.engagement.clone()
        result = env.step(action)
        s = result.info["context"]
        others = torch.ones_like(before, dtype=torch.bool)
        others[torch.arange(3), s] = False
        assert torch.equal(result.info["context_engagement"][others], before[others])
        assert torch.equal(result.info["context_engagement"][torch.arange(3), s], result.info["engagement"])


def test_feature_observations_are_fixed_per_context_and_noisy_when_asked():
    env = MultiContextEngagement(2, contexts=3, observation="features", feature_dim=5, context_period=1)
    obs = [env.reset()]
    for action in random_actions(env, 3):
        obs.append(env.step(action).obs)
    assert obs[0].shape == (2, 5) and torch.equal(obs[0], obs[3]) and not torch.equal(obs[0], obs[1])
    noisy = MultiContextEngagement(2, contexts=3, observation="features", feature_dim=5, feature_noise=0.1)
    a, b = (noisy.reset(torch.Generator().manual_seed(s)) for s in (0, 0))
    assert torch.equal(a, b) and not torch.equal(a, env.features[[0, 0]])
    assert (a - env.features[[0, 0]]).abs().max() < 0.6


def test_default_tuples_are_drawn_once_from_the_schedule_seed():
    assert default_tuples(4, 6, 0) == default_tuples(4, 6, 0) != default_tuples(4, 6, 1)
    for first, second in default_tuples(20, 6, 0):
        assert first[0] != second[0] and -80 <= first[1] <= 80 and first[1] % 10 == 0


@pytest.mark.parametrize("kwargs, message", [
    ({"contexts": 0}, "env.contexts must be a positive integer, got 0"),
    ({"observation": "pixels"}, "env.observation must be one of"),
    ({"context_mode": "often"}, "env.context_mode must be one of"),
    ({"context_prob": 1.5}, "env.context_prob must be a finite number in [0, 1], got 1.5"),
    ({"context_prob": math.nan}, "env.context_prob must be a finite number in [0, 1], got nan"),
    ({"feature_noise": -1.0}, "env.feature_noise must be a finite number >= 0, got -1.0"),
    ({"feature_dim": 2.5}, "env.feature_dim must be a positive integer, got 2.5"),
    ({"switch_period": 10.5}, "env.switch_period must be a positive integer, got 10.5"),
    ({"context_period": True}, "env.context_period must be a positive integer, got True"),
    ({"e0": 11.0}, "env.e0 must be a finite number in (0, 10], got 11.0"),
    ({"eta_up": 1.5}, "env.eta_up must be a finite number in [0, 1], got 1.5"),
    ({"sigma_star": math.inf}, "env.sigma_star must be a finite number > 0, got inf"),
    ({"stagger": "yes"}, "env.stagger must be true or false, got 'yes'"),
    ({"feature_seed": 0.5}, "env.feature_seed must be an integer, got 0.5"),
    ({"reward": "mine"}, "env.reward must be one of ['paper', 'code'], got 'mine'"),
    ({"alternate": "a1"}, "env.alternate must be null or hold one list of (action, param) tuples per context (3), "
                          "got 'a1'"),
    ({"alternate": [[("a1", 0.0)]], "contexts": 1, "num_actions": 0}, "env.num_actions must be a positive integer"),
    ({"alternate": [[("a1", math.nan)]], "contexts": 1}, "env.alternate[0][0].param must be a finite number, got nan"),
    ({"alternate": [[("a1", 0.0, 5)]], "contexts": 1}, "env.alternate[0][0] must be [action, param] (2 items), got"),
    ({"alternate": [[]], "contexts": 1}, "env.alternate[0] must be a non-empty list of [action, param] entries"),
    ({"contexts": 2, "alternate": [[("a1", 0.0)]]}, "one list of (action, param) tuples per context (2), got 1"),
    ({"alternate": [[("a9", 0.0)]], "contexts": 1}, "env.alternate[0]"),
    # the default targets were drawn in [-80, 80] whatever the range: a task that could never be solved
    ({"low": 0.0, "high": 10.0}, "[0]'s optimal parameter must lie in [env.low, env.high] = [0, 10], got "),
    ({"alternate": [[("a1", 20.0), ("a2", 200.0)]], "contexts": 1},
     "env.alternate[0][1]'s optimal parameter must lie in [env.low, env.high] = [-100, 100], got 200"),
])
def test_bad_values_raise_naming_the_key(kwargs, message):
    with pytest.raises(ValueError, match=None) as err:
        MultiContextEngagement(1, **kwargs)
    assert message in str(err.value)


def test_state_dict_round_trip_continues_identically():
    env = MultiContextEngagement(4, contexts=3, context_mode="random", context_prob=0.3)
    g = torch.Generator().manual_seed(1)
    env.reset(g)
    actions = random_actions(env, 20)
    for action in actions[:10]:
        env.step(action, g)
    state, g_state = env.state_dict(), g.get_state()
    first = [env.step(a, g) for a in actions[10:]]
    other = MultiContextEngagement(4, contexts=3, context_mode="random", context_prob=0.3)
    other.load_state_dict(state)
    g.set_state(g_state)
    second = [other.step(a, g) for a in actions[10:]]
    for x, y in zip(first, second):
        assert torch.equal(x.obs, y.obs) and torch.equal(x.reward, y.reward)


def test_command_line_runs_meta_state_on_the_multi_context_task_and_records_the_context(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torchparam.run", "env=multi_context", "explorer=meta_state", "runs=4", "steps=500",
           f"hydra.run.dir={out}", "progress=false"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert res.returncode == 0, res.stderr
    d = np.load(out / "metrics.npz")
    for name in ("context", "context_action", "context_param", "engagement", "reward", "action", "meta_state"):
        assert d[name].shape == (4, 500), name
    assert d["context_engagement"].shape == (4, 500, 3)
    assert np.array_equal(d["context"][0], (np.arange(500) // 50) % 3)
    assert np.array_equal(d["meta_state"], d["context"])  # one-hot observations: the memory is the context
    summary = json.loads((out / "summary.json").read_text())
    assert [c["context"] for c in summary["contexts"]] == [0, 1, 2]
    assert sum(c["steps"] for c in summary["contexts"]) == 2000
    assert math.isclose(np.mean([d["engagement"][d["context"] == c].mean() for c in range(3)]),
                        np.mean([c["mean_engagement"] for c in summary["contexts"]]), rel_tol=1e-5)
    assert (out / "figures" / "run.png").is_file()
