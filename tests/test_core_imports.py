"""The core imports no app: a notebook can build a task, an agent and an explorer without Hydra, and
``import torchparam`` leaves Gymnasium unloaded yet ``gymnasium.make("torchparam/...")`` works."""

import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CORE = ("torchparam", "torchparam.spaces", "torchparam.functional", "torchparam.nets", "torchparam.agent",
        "torchparam.explore", "torchparam.envs", "torchparam.filters", "torchparam.errors", "torchparam.checks",
        "torchparam.learners", "torchparam.recorder", "torchparam.experiment", "torchparam.guard")
#: What the core must not pull in: the app's libraries and modules, and Gymnasium (loaded when asked for).
APP = ("hydra", "omegaconf", "tensorboard", "matplotlib", "torchparam.config", "torchparam.sinks",
       "torchparam.checkpoint", "torchparam.app", "torchparam.dashboard", "gymnasium")


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def test_the_core_builds_and_steps_an_agent_without_the_app():
    res = run_python(f"""
        import sys, importlib
        for name in {CORE!r}:
            importlib.import_module(name)
        import torch
        from torchparam import EngagementTask, FixedExplorer, ParamActorCritic
        from torchparam.explore.base import Transition

        env = EngagementTask(2)
        agent = ParamActorCritic(2, env.obs_dim, env.space, gamma=0.9, alpha_q=0.1, alpha_critic=0.1,
                                 alpha_actor=0.1)
        explorer = FixedExplorer(2, env.space.num_actions, env.space.num_params, beta=4.0, sigma=10.0)
        g = torch.Generator().manual_seed(0)
        obs = env.reset(g)
        decision, theta = agent.act(obs, explorer, g)
        result = env.step(decision.action, g)
        explorer.observe(Transition(obs, decision.action, result.reward, result.next_obs, result.terminated,
                                    result.truncated))
        agent.update(obs, decision.action, result.reward, result.next_obs, result.terminated, theta=theta,
                     center=decision.center)
        assert result.reward.shape == (2,) and bool(torch.isfinite(result.reward).all())
        loaded = sorted(m for m in {APP!r} if m in sys.modules)
        print("LOADED", loaded)
        """)
    assert res.returncode == 0, res.stderr
    assert "LOADED []" in res.stdout, res.stdout


def test_gymnasium_make_works_after_import_torchparam_in_either_order():
    # the last two import an env's own module first: it is still being imported when Gymnasium loads
    for first, then in (("torchparam", "gymnasium"), ("gymnasium", "torchparam"),
                        ("torchparam", "gymnasium.envs.registration"), ("torchparam.envs.platform", "gymnasium"),
                        ("torchparam.envs.goal", "gymnasium")):
        res = run_python(f"""
            import importlib
            importlib.import_module("{first}")
            import {then}
            import gymnasium
            env = gymnasium.make("torchparam/Platform-v0")
            obs, info = env.reset(seed=0)
            assert obs.shape == (9,), obs.shape
            goal = gymnasium.make("torchparam/Goal-v0")
            obs, info = goal.reset(seed=0)
            assert obs.shape == (14,), obs.shape
            print("OK")
            """)
        assert res.returncode == 0 and "OK" in res.stdout, (first, then, res.stderr)


def test_the_gymnasium_adapter_loads_on_first_use():
    res = run_python("""
        import sys
        import torchparam.envs as envs
        assert "gymnasium" not in sys.modules and "torchparam.envs.gym_adapter" not in sys.modules
        adapter = envs.GymAdapter
        assert adapter.__module__ == "torchparam.envs.gym_adapter" and envs.ScaledParams is not None
        try:
            envs.NoSuchThing
        except AttributeError as err:
            assert "NoSuchThing" in str(err)
        else:
            raise AssertionError("envs.NoSuchThing gave no AttributeError")
        print("OK")
        """)
    assert res.returncode == 0 and "OK" in res.stdout, res.stderr
