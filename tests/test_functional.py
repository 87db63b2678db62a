import math

import pytest
import torch

from torchparam import functional as F


def test_td_error_hand_computed_and_no_bootstrap_through_termination():
    r = torch.tensor([1.0, 1.0])
    v = torch.tensor([2.0, 2.0])
    nv = torch.tensor([3.0, 3.0])
    term = torch.tensor([False, True])
    out = F.td_error(r, v, nv, term, 0.9)
    assert torch.allclose(out, torch.tensor([1.0 + 0.9 * 3.0 - 2.0, 1.0 - 2.0]))


def test_q_learning_error_uses_max_of_next_values():
    q = torch.tensor([[1.0, 2.0, 0.0]])
    nq = torch.tensor([[0.5, 4.0, 1.0]])
    out = F.q_learning_error(torch.tensor([0.3]), q, nq, torch.tensor([2]), torch.tensor([False]), 0.5)
    assert out.item() == pytest.approx(0.3 + 0.5 * 4.0 - 0.0)


def test_boltzmann_logits_scale_by_beta_and_clamp_at_700():
    vals = torch.tensor([[1.0, 200.0], [1.0, 2.0]])
    out = F.boltzmann_logits(vals, torch.tensor([4.0, 2.0]))
    assert out.tolist() == [[4.0, 700.0], [2.0, 4.0]]
    assert F.boltzmann_logits(vals, torch.tensor([4.0, 2.0]), clamp=None)[0, 1].item() == 800.0


def test_sample_categorical_follows_softmax_probabilities():
    g = torch.Generator().manual_seed(0)
    logits = torch.log(torch.tensor([[0.2, 0.5, 0.3]])).expand(30000, -1)
    action, probs = F.sample_categorical(logits, g)
    freq = torch.bincount(action, minlength=3).float() / 30000
    assert torch.allclose(probs[0], torch.tensor([0.2, 0.5, 0.3]), atol=1e-6)
    assert torch.allclose(freq, probs[0], atol=0.015)  # ~5 standard errors


def test_actor_step_delta_rule_moves_every_step_in_proportion_to_delta():
    out = F.actor_step(torch.tensor([0.5, -0.5]), torch.tensor([[10.0], [10.0]]), torch.tensor([[4.0], [4.0]]), 0.2)
    assert out[:, 0].tolist() == pytest.approx([0.2 * 0.5 * 6.0, 0.2 * -0.5 * 6.0])


def test_actor_step_cacla_rule_moves_only_when_delta_positive_and_ignores_its_size():
    out = F.actor_step(torch.tensor([0.5, -0.5]), torch.tensor([[10.0], [10.0]]), torch.tensor([[4.0], [4.0]]),
                       0.2, rule="cacla")
    assert out[:, 0].tolist() == pytest.approx([0.2 * 6.0, 0.0])


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match=r"next_value must have shape \[2\], got \[3\]"):
        F.td_error(torch.zeros(2), torch.zeros(2), torch.zeros(3), torch.zeros(2, dtype=torch.bool), 0.9)
    with pytest.raises(ValueError, match="actor rule must be"):
        F.actor_step(torch.zeros(1), torch.zeros(1, 1), torch.zeros(1, 1), 0.1, rule="sometimes")


def test_one_hot_coefficient_places_value_at_index():
    out = F.one_hot_coefficient(torch.tensor([2, 0]), torch.tensor([1.5, -1.0]), 3)
    assert out.tolist() == [[0.0, 0.0, 1.5], [-1.0, 0.0, 0.0]]


@pytest.mark.parametrize("shape", [(683, 6), (10000, 6), (5000,)])
@pytest.mark.parametrize("seed", [0, 7])
def test_fast_exponential_draws_the_numbers_of_exponential_and_leaves_the_same_state(shape, seed):
    from torchparam.functional import FAST_EXPONENTIAL_MIN, exponential

    assert math.prod(shape) >= FAST_EXPONENTIAL_MIN  # the vectorised path
    g1, g2 = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
    for _ in range(3):
        assert torch.equal(exponential(shape, g1), torch.empty(shape).exponential_(generator=g2))
    assert torch.equal(g1.get_state(), g2.get_state())
    small = exponential((2, 3), g1, dtype=torch.float64)  # float64 and small draws: exponential_ itself
    assert torch.equal(small, torch.empty(2, 3, dtype=torch.float64).exponential_(generator=g2))
