import pytest
import torch

from torchparam.spaces import ParamActionSpace, action_names


def test_clip_keeps_parameters_within_each_actions_bounds():
    space = ParamActionSpace(torch.tensor([[0.0], [-1.0]]), torch.tensor([[30.0], [1.0]]))
    out = space.clip(torch.tensor([0, 1, 0]), torch.tensor([[40.0], [-3.0], [-5.0]]))
    assert out.tolist() == [[30.0], [-1.0], [0.0]]


def test_grid_clip_snaps_to_nearest_grid_point():
    space = ParamActionSpace.uniform(6, 1, -100, 100, grid_points=41)
    out = space.clip(torch.tensor([0, 0]), torch.tensor([[-47.0], [3.0]]))
    assert out.tolist() == [[-45.0], [5.0]]


def test_grid_gaussian_far_outside_grid_picks_nearest_point_instead_of_underflowing():
    space = ParamActionSpace.uniform(6, 1, -100, 100, grid_points=41)
    g = torch.Generator().manual_seed(0)
    # exp(-(1e4 - x)^2 / (2 * 0.1^2)) underflows to 0 at every grid point; log-space sampling must not
    out = space.gaussian(torch.tensor([0, 3]), torch.tensor([[1e4], [-1e4]]), torch.tensor([[0.1], [0.1]]), g)
    assert out.tolist() == [[100.0], [-100.0]]


def test_grid_gaussian_matches_renormalised_grid_density():
    space = ParamActionSpace.uniform(1, 1, -100, 100, grid_points=41)
    g = torch.Generator().manual_seed(1)
    n = 40000
    out = space.gaussian(torch.zeros(n, dtype=torch.long), torch.full((n, 1), 10.0), torch.full((n, 1), 7.0), g)
    grid = space.grid
    density = torch.exp(-((grid - 10.0) ** 2) / (2 * 49.0))
    density = density / density.sum()
    freq = torch.stack([(out[:, 0] == v).float().mean() for v in grid])
    # standard error of a frequency near 0.27 with 40000 draws is ~0.0022; allow 5 of them
    assert torch.allclose(freq, density, atol=0.011)


def test_continuous_gaussian_has_requested_mean_and_width_and_is_clipped():
    space = ParamActionSpace.uniform(2, 1, -100, 100)
    g = torch.Generator().manual_seed(2)
    n = 20000
    out = space.gaussian(torch.zeros(n, dtype=torch.long), torch.full((n, 1), -20.0), torch.full((n, 1), 10.0), g)
    assert abs(out.mean().item() + 20.0) < 0.3 and abs(out.std().item() - 10.0) < 0.3
    edge = space.gaussian(torch.zeros(n, dtype=torch.long), torch.full((n, 1), 95.0), torch.full((n, 1), 20.0), g)
    assert edge.max().item() == 100.0 and (edge == 100.0).float().mean() > 0.3


def test_uniform_sample_covers_bounds():
    space = ParamActionSpace(torch.tensor([[0.0], [10.0]]), torch.tensor([[1.0], [20.0]]))
    g = torch.Generator().manual_seed(3)
    out = space.uniform_sample(torch.tensor([1] * 1000), g)
    assert out.min() >= 10.0 and out.max() <= 20.0 and out.std() > 2.0


def test_invalid_bounds_and_bad_actions_raise_clear_errors():
    with pytest.raises(ValueError, match="low < high"):
        ParamActionSpace(torch.tensor([[1.0]]), torch.tensor([[1.0]]))
    space = ParamActionSpace.uniform(3, 1, -1, 1)
    with pytest.raises(ValueError, match=r"action must be a \[2\] integer tensor, got \(2,\) torch.float32"):
        space.check(torch.zeros(2), torch.zeros(2, 1), 2)
    with pytest.raises(ValueError, match=r"param must be a \[2, 1\] float tensor, got \(2,\)"):
        space.check(torch.zeros(2, dtype=torch.long), torch.zeros(2), 2)
    with pytest.raises(ValueError, match=r"action must lie in \[0, 2\]"):
        space.check(torch.tensor([0, 3]), torch.zeros(2, 1), 2)


def test_action_names_are_one_based():
    assert action_names(3) == ["a1", "a2", "a3"]
