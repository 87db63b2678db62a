"""check_env: every tensor environment keeps the TensorEnv contract, and broken ones are named."""

import pytest
import torch

from torchparam.envs import EngagementTask, MultiContextEngagement, StepResult, TensorEnv, check_env
from torchparam.envs.check import EnvCheckError
from torchparam.errors import ConfigError
from torchparam.spaces import ParamActionSpace

ENVS = {
    "engagement-paper-continuous": lambda: EngagementTask(3),
    "engagement-code-grid-tcds": lambda: EngagementTask(3, reward="code", params="grid", features="tcds"),
    "engagement-schedule": lambda: EngagementTask(2, schedule=[[0, "a1", 0.0], [3, "a2", 50.0]]),
    "multi-context-cycle": lambda: MultiContextEngagement(3, contexts=2, context_period=2),
    "multi-context-random-features": lambda: MultiContextEngagement(
        3, contexts=3, context_mode="random", context_prob=0.5, observation="features", feature_noise=0.1),
}


@pytest.mark.parametrize("name", sorted(ENVS))
def test_engagement_tasks_pass_check_env(name):
    check_env(ENVS[name](), steps=6)


def test_batched_platform_and_its_scaled_form_pass_check_env():
    from torchparam.envs.gym_adapter import platform

    check_env(platform(3, max_steps=3), steps=8, seed=1)  # episodes end and reset inside the roll
    check_env(platform(2, rescale=False), steps=4)


def test_gym_adapter_passes_check_env_without_a_state_to_resume():
    from torchparam.envs.gym_adapter import GymAdapter

    env = GymAdapter(2, id="torchparam/Platform-v0", seed=0, make_kwargs={"max_steps": 3})
    try:
        check_env(env, steps=5)
    finally:
        env.close()


class Broken(TensorEnv):
    """A one-state task whose defect a test picks."""

    def __init__(self, defect=None, runs=2):
        self.runs, self.obs_dim, self.defect = runs, 1, defect
        self.space = ParamActionSpace.uniform(2, 1, -1.0, 1.0)
        self.total = torch.zeros(runs)

    def reset(self, generator=None):
        self.total = torch.zeros(self.runs)
        return torch.ones(self.runs, 1 if self.defect != "obs" else 2)

    def step(self, action, generator=None):
        noise = torch.rand(self.runs) if self.defect == "global" else torch.rand(self.runs, generator=generator)
        self.total = self.total + noise
        obs = torch.ones(self.runs, 1)
        no = torch.zeros(self.runs, dtype=torch.bool)
        reward = self.total.clone()
        if self.defect == "reward":
            reward = reward[:, None]
        if self.defect == "nan":
            reward[0] = float("nan")
        done = no.float() if self.defect == "done" else no
        info = {"total": self.total[:1]} if self.defect == "info" else {"total": self.total}
        return StepResult(obs, reward, done, no, obs, info)

    def state_dict(self):
        return {"total": self.total.clone() * (0 if self.defect == "state" else 1)}

    def load_state_dict(self, state):
        self.total = state["total"].clone()


def test_a_correct_env_passes():
    check_env(Broken())


@pytest.mark.parametrize("defect, message", [
    ("obs", "reset(): the observation must be a [2, 1] float tensor, got [2, 2] torch.float32"),
    ("reward", "step() #1.reward must be a [2] float tensor, got [2, 1] torch.float32"),
    ("nan", "step() #1.reward must be finite"),
    ("done", "step() #1.terminated must be a [2] bool tensor, got [2] torch.float32"),
    ("info", "step() #1.info['total'] must be a tensor leading with R = 2, got [1] torch.float32"),
    ("global", "two rolls from reset with the same seed differ"),
    ("state", "after load_state_dict of the state of step 2, the steps differ"),
])
def test_broken_envs_are_named_with_what_was_expected(defect, message):
    with pytest.raises(EnvCheckError) as err:
        check_env(Broken(defect), steps=4)
    assert f"check_env(Broken): {message}" in str(err.value)


def test_check_env_leaves_the_global_rng_as_it_found_it():
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    check_env(Broken(), steps=2)
    assert torch.equal(torch.rand(3), expected)


def test_check_env_refuses_a_non_env_and_bad_steps():
    with pytest.raises(EnvCheckError, match="env must be a TensorEnv, got int"):
        check_env(3)
    with pytest.raises(ConfigError, match="check_env: steps must be an integer >= 2, got 1"):
        check_env(Broken(), steps=1)
