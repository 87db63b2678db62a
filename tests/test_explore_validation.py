"""Every explorer refuses settings that cannot work: NaN or infinite hyper-parameters, a clamp <= 0, tables that
cannot fit in memory, and action values of a task with another number of actions."""

import math

import pytest
import torch

from torchparam.agent import ParamActorCritic
from torchparam.errors import ConfigError
from torchparam.explore import EpsilonExplorer, FixedExplorer, KalmanExplorer, MetaExplorer, MetaStateExplorer
from torchparam.explore.base import Transition, copy_derived, derived
from torchparam.spaces import ParamAction, ParamActionSpace

EXPLORERS = [FixedExplorer, MetaExplorer, MetaStateExplorer, KalmanExplorer, EpsilonExplorer]


def build(cls, runs=2, num_actions=3, **kwargs):
    return cls(runs, num_actions, 1, **kwargs)


def decide(explorer, num_actions=3, runs=2, scale=10.0):
    space = ParamActionSpace.uniform(num_actions, 1, -100, 100)
    q = torch.arange(float(num_actions)).expand(runs, num_actions) * scale
    obs = torch.eye(4)[:runs] if isinstance(explorer, MetaStateExplorer) else torch.ones(runs, 1)
    return explorer.act(obs, q, torch.zeros(runs, num_actions, 1), space, torch.Generator().manual_seed(0))


@pytest.mark.parametrize("cls", EXPLORERS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("clamp", [-math.inf, 0.0, -700.0, math.nan, "700"])
def test_a_clamp_that_is_not_null_or_positive_is_refused(cls, clamp):
    """clamp=-inf clamped every logit to -inf, so every probability was NaN."""
    with pytest.raises(ConfigError, match=rf"^explorer.clamp must be null or a number > 0, got {clamp!r}$"):
        build(cls, clamp=clamp)


@pytest.mark.parametrize("cls", EXPLORERS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("clamp", [None, math.inf, 700])
def test_no_clamp_or_an_infinite_one_gives_finite_probabilities(cls, clamp):
    """Values 1e5 apart: beta Q is far past exp's float32 range (88) and past the clamp of 700, so only a
    softmax that subtracts its maximum stays finite without a clamp."""
    decision = decide(build(cls, clamp=clamp), scale=1e5)
    assert torch.isfinite(decision.probs).all() and torch.allclose(decision.probs.sum(1), torch.ones(2))


@pytest.mark.parametrize("cls", EXPLORERS, ids=lambda c: c.__name__)
def test_every_hyper_parameter_refuses_nan_and_infinity(cls):
    """The fixed explorer used to run with beta=nan (every probability NaN) or beta=inf."""
    for name in cls.HPARAMS:
        for value in (math.nan, math.inf, -math.inf):
            with pytest.raises(ConfigError, match=rf"^explorer.{name} must be .*, got {value!r}$"):
                build(cls, **{name: value})


@pytest.mark.parametrize("beta", [math.nan, math.inf])
def test_fixed_beta_must_be_finite(beta):
    with pytest.raises(ConfigError, match=rf"^explorer.beta must be a finite number >= 0, got {beta}$"):
        FixedExplorer(1, 3, 1, beta=beta)


def test_meta_state_refuses_tables_that_cannot_fit_in_memory():
    """``explorer=meta_state explorer.states=100000000 runs=2`` allocated until the kernel killed the process."""
    with pytest.raises(ConfigError, match=r"^explorer.states=100000000000 needs 21800.0 GB for the memories of 2 runs "
                                          r"x 100000000000 states x 6 actions, more than the [0-9.]+ GB allowed, "
                                          r"half of the [0-9.]+ GB of memory available"):
        MetaStateExplorer(2, 6, 1, states=10**11)
    assert MetaStateExplorer.table_bytes(2, 10**8, 6) == 2 * 10**8 * 109


def test_kalman_refuses_filters_that_cannot_fit_in_memory():
    with pytest.raises(ConfigError, match=r"^explorer.states=10000 needs 172.8 GB for the Kalman filters of 2 runs "
                                          r"over 10000 states x 6 actions \(60000 values: covariance and sigma points\)"
                                          r", more than the [0-9.]+ GB allowed, half of the [0-9.]+ GB of memory "
                                          r"available"):
        KalmanExplorer(2, 6, 1, states=10**4)


@pytest.mark.parametrize("cls", EXPLORERS, ids=lambda c: c.__name__)
def test_q_of_a_task_with_another_number_of_actions_is_refused(cls):
    """A KalmanExplorer built for 3 actions ran on a 6-action task through the Python API."""
    explorer = build(cls, num_actions=3)
    obs = torch.eye(4)[:2] if cls is MetaStateExplorer else torch.ones(2, 1)
    message = rf"^explorer={cls.__name__} was built for num_actions=3, but q has shape \[2, 6\] \(6 actions\)"
    with pytest.raises(ConfigError, match=message):
        explorer(obs, torch.zeros(2, 6))
    state = {k: v.clone() for k, v in explorer.state_dict().items()}
    with pytest.raises(ConfigError, match=message):
        decide(explorer, num_actions=6)
    for k, v in explorer.state_dict().items():  # refused before anything changed (the Kalman filter's prediction)
        assert torch.equal(v, state[k]), k
    with pytest.raises(ConfigError, match=r"but q has shape \[2\]"):
        explorer(obs, torch.zeros(2))


def test_kalman_built_for_three_actions_refuses_a_six_action_step():
    explorer = KalmanExplorer(2, 3, 1, gamma=0.9)
    one, no = torch.ones(2, 1), torch.zeros(2, dtype=torch.bool)
    explorer.observe(Transition(one, ParamAction(torch.tensor([0, 2]), torch.zeros(2, 1)), torch.ones(2), one, no, no))
    with pytest.raises(ConfigError, match="built for num_actions=3, but q has shape"):
        decide(explorer, num_actions=6)


def test_sigma_zero_above_sigma_max_is_refused_naming_both():
    for cls in (MetaExplorer, MetaStateExplorer, KalmanExplorer):
        with pytest.raises(ConfigError, match=r"^explorer.sigma_zero must lie in \(0, explorer.sigma_max = 5.0\], "
                                              r"got 6.0 in run 0$"):
            build(cls, sigma_max=5.0, sigma_zero=6.0)


@pytest.mark.parametrize("kwargs, message", [
    ({"gamma": math.nan}, "agent.gamma must be a finite number in [0, 1], got nan"),
    ({"alpha_q": math.inf}, "agent.alpha_q must be a finite number >= 0, got inf"),
    ({"alpha_critic": math.nan}, "agent.alpha_critic must be a finite number >= 0, got nan"),
    ({"alpha_actor": -math.inf}, "agent.alpha_actor must be a finite number >= 0, got -inf"),
    ({"theta_init": math.nan}, "agent.theta_init must be a finite number, got nan"),
    ({"hidden": (8, 0)}, "agent.hidden[1] must be a positive integer, got 0"),
    ({"activation": "gelu"}, "agent.activation must be one of ['elu', 'relu', 'tanh'], got 'gelu'"),
])
def test_agent_refuses_nan_and_infinite_rates(kwargs, message):
    with pytest.raises(ConfigError) as err:
        ParamActorCritic(2, 1, ParamActionSpace.uniform(3, 1, -1, 1), **kwargs)
    assert str(err.value) == message


def test_copy_derived_carries_the_memo_of_every_submodule():
    source, target = KalmanExplorer(2, 3, 1), KalmanExplorer(2, 3, 1)
    derived(source, "shift", lambda a: a + 1, source.sigma_max)
    derived(source.filter, "seen", lambda a: a * 2, source.filter.mean)
    copy_derived(source, target)
    assert target.__dict__["_derived"]["shift"] is source.__dict__["_derived"]["shift"]
    assert target.filter.__dict__["_derived"]["seen"] is source.filter.__dict__["_derived"]["seen"]
    with pytest.raises(ValueError):
        copy_derived(source, FixedExplorer(2, 3, 1))  # different module trees
