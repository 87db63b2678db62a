"""Target and gradient maths of the deep learners against hand-computed cases."""

from __future__ import annotations

import pytest
import torch

from torchparam.errors import ConfigError
from torchparam.learners.targets import (
    bootstrapped_target,
    cacla_direction,
    discounted_returns,
    invert_gradients,
    mixed_target,
    n_step_return,
)

pytestmark = pytest.mark.usefixtures("one_thread")

F, T = False, True


def _b(rows):
    return torch.tensor(rows, dtype=torch.bool)


def test_n_step_return_full_window_bootstraps_with_gamma_to_the_n():
    out = n_step_return(torch.tensor([[[1.0, 2.0, 3.0]]]), _b([[[F, F, F]]]), _b([[[F, F, F]]]), _b([[[T, T, T]]]), 0.5)
    assert out.reward.item() == pytest.approx(1 + 0.5 * 2 + 0.25 * 3)
    assert out.discount.item() == pytest.approx(0.125)
    assert out.last.item() == 2


def test_n_step_return_stops_at_termination_without_bootstrap():
    # the second transition terminates: reward 1 + 0.9 * 2, the third (next episode) is not counted
    out = n_step_return(torch.tensor([[[1.0, 2.0, 100.0]]]), _b([[[F, T, F]]]), _b([[[F, T, F]]]), _b([[[T, T, T]]]),
                        0.9)
    assert out.reward.item() == pytest.approx(1 + 0.9 * 2)
    assert out.discount.item() == 0.0
    assert out.last.item() == 1


def test_n_step_return_bootstraps_through_truncation():
    out = n_step_return(torch.tensor([[[1.0, 2.0, 100.0]]]), _b([[[F, F, F]]]), _b([[[T, F, F]]]), _b([[[T, T, T]]]),
                        0.9)
    assert out.reward.item() == pytest.approx(1.0)
    assert out.discount.item() == pytest.approx(0.9)  # a time limit: bootstrap from the final state
    assert out.last.item() == 0


def test_n_step_return_stops_before_missing_transitions_and_per_run_gamma():
    rewards = torch.tensor([[[1.0, 1.0, 1.0]], [[1.0, 1.0, 1.0]]])
    no = _b([[[F, F, F]], [[F, F, F]]])
    valid = _b([[[T, T, F]], [[T, T, T]]])
    out = n_step_return(rewards, no, no, valid, torch.tensor([0.5, 1.0]))
    assert out.reward.tolist() == [[1.5], [3.0]]
    assert out.discount.tolist() == [[0.25], [1.0]]
    assert out.last.tolist() == [[1], [2]]


def test_n_step_return_of_one_step_is_the_q_learning_target():
    r = torch.tensor([[[2.0]], [[3.0]]])
    term = _b([[[T]], [[F]]])
    out = n_step_return(r, term, term, _b([[[T]], [[T]]]), 0.9)
    y = bootstrapped_target(out.reward, out.discount, torch.tensor([[10.0], [10.0]]))
    assert y.tolist() == [[2.0], [pytest.approx(12.0)]]


def test_n_step_return_checks_shapes():
    with pytest.raises(ConfigError, match="terminated must have shape"):
        n_step_return(torch.zeros(1, 2, 3), torch.zeros(1, 2, 2, dtype=torch.bool),
                      torch.zeros(1, 2, 3, dtype=torch.bool), torch.ones(1, 2, 3, dtype=torch.bool), 0.9)
    with pytest.raises(ConfigError, match=r"rewards must be \[R, B, n\]"):
        n_step_return(torch.zeros(2, 3), torch.zeros(2, 3, dtype=torch.bool), torch.zeros(2, 3, dtype=torch.bool),
                      torch.ones(2, 3, dtype=torch.bool), 0.9)


def test_discounted_returns_by_hand():
    rewards = torch.tensor([[1.0, 2.0, 4.0], [5.0, 7.0, 99.0]])
    mask = _b([[T, T, T], [T, T, F]])
    g = discounted_returns(rewards, mask, 0.5)
    assert g.tolist() == [[1 + 0.5 * 2 + 0.25 * 4, 2 + 0.5 * 4, 4.0], [5 + 0.5 * 7, 7.0, 0.0]]


def test_mixed_target_by_hand_and_falls_back_where_unknown():
    mc, td = torch.tensor([[2.0, 2.0]]), torch.tensor([[1.0, 1.0]])
    assert mixed_target(mc, td, 0.25).tolist() == [[1.25, 1.25]]
    assert mixed_target(mc, td, 0.25, _b([[T, F]])).tolist() == [[1.25, 1.0]]
    assert mixed_target(mc, td, torch.tensor([1.0])).tolist() == [[2.0, 2.0]]


def test_inverting_gradients_hand_case():
    # bounds [-1, 1] (range 2): up-steps scale by (1 - x) / 2, down-steps by (x + 1) / 2
    grad = torch.tensor([2.0, 2.0, -2.0, -2.0, 2.0])
    x = torch.tensor([0.0, 0.5, 0.5, -1.0, 1.5])
    out = invert_gradients(grad, x, -1.0, 1.0)
    assert out.tolist() == [1.0, 0.5, -1.5, -0.0, -0.5]  # past the upper bound an up-step reverses
    # per-parameter bounds [0, 10]
    out = invert_gradients(torch.tensor([1.0, -1.0]), torch.tensor([2.0, 2.0]), torch.tensor([0.0, 0.0]),
                           torch.tensor([10.0, 10.0]))
    assert out.tolist() == [pytest.approx(0.8), pytest.approx(-0.2)]


def test_cacla_direction_moves_only_toward_better_executed_parameters():
    executed = torch.tensor([[[1.0], [1.0]]])
    current = torch.tensor([[[0.0], [0.5]]])
    out = cacla_direction(executed, current, torch.tensor([[2.0, -1.0]]))
    assert out.tolist() == [[[2.0], [0.0]]]
