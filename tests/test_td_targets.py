"""TD targets bootstrap through truncation (a time limit) and never through termination, everywhere."""

import pytest
import torch

from torchparam.agent import ParamActorCritic
from torchparam.envs.base import StepResult, TensorEnv
from torchparam.envs.gym_adapter import GymAdapter
from torchparam.envs.platform import BatchedPlatform
from torchparam.experiment import Experiment
from torchparam.explore.base import Transition
from torchparam.explore.fixed import FixedExplorer
from torchparam.explore.kalman import KalmanExplorer
from torchparam.filters.ktd import KalmanTD
from torchparam.functional import q_learning_error, td_error
from torchparam.spaces import ParamAction, ParamActionSpace

S0, S1 = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]])


class OneStepEpisodes(TensorEnv):
    """From s0 every action reaches s1 with reward 1, and the episode ends there (``ending``); obs is s0 again."""

    def __init__(self, runs, ending):
        self.runs, self.obs_dim, self.ending = runs, 2, ending
        self.space = ParamActionSpace.uniform(2, 1, -1.0, 1.0)

    def reset(self, generator=None):
        return S0.expand(self.runs, -1).clone()

    def step(self, action, generator=None):
        flag = torch.full((self.runs,), True)
        no = torch.zeros(self.runs, dtype=torch.bool)
        terminated, truncated = (flag, no) if self.ending == "terminated" else (no, flag)
        final = S1.expand(self.runs, -1).clone()
        return StepResult(self.reset(), torch.ones(self.runs), terminated, truncated, final, {})


def tabular_agent(runs=1):
    agent = ParamActorCritic(runs, 2, ParamActionSpace.uniform(2, 1, -1.0, 1.0), gamma=0.5, alpha_q=0.5,
                             alpha_critic=0.5, alpha_actor=0.5)
    with torch.no_grad():  # V(s0) = 0, V(s1) = 4; Q(s0) = (0, 0), Q(s1) = (2, 6)
        agent.critic.layers[0].weight[:] = torch.tensor([[0.0], [4.0]])
        agent.qhead.layers[0].weight[:] = torch.tensor([[0.0, 0.0], [2.0, 6.0]])
    return agent


def test_pure_functions_mask_only_termination():
    r, v, nv = torch.ones(2), torch.zeros(2), torch.full((2,), 4.0)
    assert td_error(r, v, nv, torch.tensor([False, True]), 0.5).tolist() == [3.0, 1.0]
    q, nq = torch.zeros(2, 2), torch.tensor([[2.0, 6.0], [2.0, 6.0]])
    assert q_learning_error(r, q, nq, torch.tensor([0, 1]), torch.tensor([False, True]), 0.5).tolist() == [4.0, 1.0]


@pytest.mark.parametrize("ending, bootstrap", [("truncated", True), ("terminated", False)])
def test_agent_update_bootstraps_from_next_obs_only_when_not_terminated(ending, bootstrap):
    agent = tabular_agent()
    env = OneStepEpisodes(1, ending)
    result = env.step(ParamAction(torch.tensor([0]), torch.zeros(1, 1)))
    update = agent.update(env.reset(), ParamAction(torch.tensor([0]), torch.zeros(1, 1)), result.reward,
                          result.next_obs, result.terminated)
    assert update.td_error.item() == (1.0 + 0.5 * 4.0 if bootstrap else 1.0)
    assert update.q_error.item() == (1.0 + 0.5 * 6.0 if bootstrap else 1.0)


class Recording(FixedExplorer):
    def observe(self, transition):
        self.seen = transition


@pytest.mark.parametrize("ending, bootstrap", [("truncated", True), ("terminated", False)])
def test_the_loop_hands_next_obs_and_termination_to_agent_and_explorer(ending, bootstrap):
    env = OneStepEpisodes(3, ending)
    explorer = Recording(3, 2, 1)
    exp = Experiment(env, tabular_agent(3), explorer, steps=2, generator=torch.Generator().manual_seed(0))
    exp.step()
    td = exp.recorder.buffers["td_error"][:, 0]
    assert td.tolist() == [3.0 if bootstrap else 1.0] * 3
    assert torch.equal(explorer.seen.next_obs, S1.expand(3, -1)) and torch.equal(exp.obs, S0.expand(3, -1))
    assert explorer.seen.terminated.tolist() == [not bootstrap] * 3
    assert explorer.seen.truncated.tolist() == [bootstrap] * 3


def test_kalman_explorer_bootstraps_through_truncation_not_termination():
    def corrected(terminated, truncated):
        ex = KalmanExplorer(1, 2, 1, gamma=0.5, states=2)
        with torch.no_grad():
            ex.filter.mean[:] = torch.tensor([[0.0, 0.0, 2.0, 6.0]])
        ex.observe(Transition(S0, ParamAction(torch.tensor([1]), torch.zeros(1, 1)), torch.ones(1), S1,
                              torch.tensor([terminated]), torch.tensor([truncated])))
        return ex.filter.mean.clone()

    running, cut, ended = corrected(False, False), corrected(False, True), corrected(True, False)
    assert torch.equal(running, cut) and not torch.equal(cut, ended)
    reference = KalmanTD(1, 4, gamma=0.5)
    with torch.no_grad():
        reference.mean[:] = torch.tensor([[0.0, 0.0, 2.0, 6.0]])
    reference.predict()
    reference.update(torch.tensor([1]), torch.ones(1))  # no bootstrap: the observation is theta(s0, a2)
    assert torch.allclose(ended, reference.mean)


def test_batched_platform_truncation_keeps_the_state_reached_in_next_obs():
    env = BatchedPlatform(2, max_steps=2)
    g = torch.Generator().manual_seed(0)
    obs = env.reset(g)
    stand = ParamAction(torch.tensor([0, 0]), torch.zeros(2, 1))
    env.step(stand, g)
    result = env.step(stand, g)
    assert result.truncated.all() and not result.terminated.any()
    assert torch.equal(result.obs, obs)  # reset
    assert not torch.equal(result.next_obs, obs)  # the enemy has moved: the state the time limit cut


def test_gym_adapter_truncation_keeps_the_final_observation_for_the_td_target():
    env = GymAdapter(2, id="torchparam/Platform-v0", seed=0, make_kwargs={"max_steps": 2})
    obs = env.reset()
    stand = ParamAction(torch.tensor([0, 0]), torch.zeros(2, 1))
    env.step(stand)
    result = env.step(stand)
    assert result.truncated.all() and not result.terminated.any()
    assert torch.equal(result.obs, obs) and not torch.equal(result.next_obs, obs)
