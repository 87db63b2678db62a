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


def test_meta_update_follows_the_paper_and_each_reading():
    r, zero = torch.tensor([1.0, 1.0]), torch.zeros(2)
    tau1, tau2, mu = torch.tensor([2.0, 2.0]), torch.tensor([4.0, 4.0]), torch.tensor([1.0, 1.0])
    m0 = torch.tensor([1.0, 1.0])
    r_short, r_long, m = F.meta_update(r, zero, zero, m0, tau1, tau2, mu)
    assert r_short.tolist() == [0.5, 0.5] and r_long.tolist() == [0.125, 0.125] and m.tolist() == [1.375, 1.375]
    # per run: run 0 filters r and reads directly, run 1 filters r_short and integrates with a gain of 2
    _, r_long, m = F.meta_update(r, zero, zero, m0, tau1, tau2, mu, filter_r=torch.tensor([True, False]),
                                 integrated=torch.tensor([False, True]), gain=torch.tensor([2.0, 2.0]))
    assert r_long.tolist() == [0.25, 0.125] and m.tolist() == [0.25, 1.0 + 2 * 0.375]
    # a bool for every run gives the same numbers as a tensor of that bool, bit for bit
    g = torch.Generator().manual_seed(0)
    args = [torch.randn(5, generator=g) for _ in range(4)] + [torch.rand(5, generator=g) + 1 for _ in range(3)]
    for flag in (True, False):
        fast = F.meta_update(*args, filter_r=flag, integrated=flag)
        full = F.meta_update(*args, filter_r=torch.full((5,), flag), integrated=torch.full((5,), flag))
        assert all(torch.equal(a, b) for a, b in zip(fast, full))
    assert all(not x.requires_grad for x in fast)


def test_meta_maths_check_their_shapes():
    one, two = torch.ones(1), torch.ones(2)
    with pytest.raises(ValueError, match=r"^tau2 must have shape \[2\], got \[1\]$"):
        F.meta_update(two, two, two, two, two, one, two)
    with pytest.raises(ValueError, match=r"^integrated must have shape \[2\], got \[1\]$"):
        F.meta_update(two, two, two, two, two, two, two, integrated=torch.tensor([True]))
    with pytest.raises(ValueError, match=r"^b0 must have shape \[2\], got \[1\]$"):
        F.affine_beta(two, two, one)
    with pytest.raises(ValueError, match=r"^sigma_zero must have shape \[2\], got \[1\]$"):
        F.sigmoid_width(torch.zeros(2, 3), two, one)


def test_affine_beta_and_sigmoid_width_are_f_and_g():
    m = torch.tensor([-10.0, 0.0, 1.0])
    assert F.affine_beta(m, torch.ones(3), torch.full((3,), 5.0)).tolist() == [0.0, 5.0, 6.0]  # floored at 0
    sigma_max, sigma_zero = torch.full((3,), 20.0), torch.ones(3)
    width = F.sigmoid_width(m, sigma_max, sigma_zero)
    assert width.tolist() == pytest.approx((20.0 / (1 + 19.0 * torch.exp(m))).tolist())
    assert width[1].item() == pytest.approx(1.0)  # G(0) = sigma_zero
    assert F.sigmoid_width(torch.full((3,), -1e4), sigma_max, sigma_zero).tolist() == [20.0] * 3  # no overflow
    per_action = F.sigmoid_width(m[:, None].expand(3, 2), sigma_max, sigma_zero)
    assert torch.equal(per_action, width[:, None].expand(3, 2))


def test_epsilon_explore_draws_the_uniform_then_the_action_and_compares_with_epsilon():
    gen, ref = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    eps = torch.tensor([0.0, 1.0, 0.5, 0.5])
    explore, action = F.epsilon_explore(eps, 5, gen)
    u = torch.rand(4, generator=ref)
    assert explore.tolist() == [False, True, bool(u[2] < 0.5), bool(u[3] < 0.5)]
    assert torch.equal(action, torch.randint(5, (4,), generator=ref))
    assert torch.equal(gen.get_state(), ref.get_state())  # two draws, nothing else


def test_linear_anneal_hand_computed_held_at_the_end_and_zero_length():
    initial, final = torch.tensor([1.0, 1.0, 0.5]), torch.tensor([0.1, 0.1, 0.0])
    done = torch.tensor([0, 250, 2000])
    # 1 + (0.1 - 1) * 0 = 1; 1 - 0.9 * 250 / 1000 = 0.775; past the end: final
    assert torch.allclose(F.linear_anneal(done, 1000, initial, final), torch.tensor([1.0, 0.775, 0.0]))
    out = F.linear_anneal(done, 0, initial, final)
    assert torch.equal(out, final) and out.data_ptr() != final.data_ptr()  # a copy: the caller may write it
