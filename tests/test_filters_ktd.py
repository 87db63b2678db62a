"""Tests of the batched Kalman temporal-difference filter."""

import doctest
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from torchparam.filters import ktd as ktd_module  # noqa: E402
from torchparam.filters.ktd import KalmanTD  # noqa: E402

F64 = torch.float64


def numpy_kalman(P, theta, h, r, var_obs):
    """One step of an ordinary Kalman filter with a linear observation r = h theta + noise."""
    S = h @ P @ h + var_obs
    K = P @ h / S
    return theta + K * (r - h @ theta), P - S * np.outer(K, K)


def numpy_unscented(theta, P, a, next_idx, r, gamma, kappa, var_obs, weights="code"):
    """Independent numpy version of one unscented KTD step (max inside every sigma point)."""
    n = len(theta)
    L = np.linalg.cholesky((n + kappa) * P)
    X = [theta] + [theta + L[:, j] for j in range(n)] + [theta - L[:, j] for j in range(n)]
    wj = 1 / (2 * n + kappa) if weights == "code" else 1 / (2 * (n + kappa))
    w = [kappa / (n + kappa)] + [wj] * (2 * n)
    rs = [x[a] - (gamma * max(x[m] for m in next_idx) if next_idx is not None else 0.0) for x in X]
    r_hat = sum(wi * ri for wi, ri in zip(w, rs))
    p_r = sum(wi * (ri - r_hat) ** 2 for wi, ri in zip(w, rs)) + var_obs
    p_xr = sum(wi * (x - theta) * (ri - r_hat) for wi, x, ri in zip(w, X, rs))
    K = p_xr / p_r
    return theta + K * (r - r_hat), P - p_r * np.outer(K, K), r - r_hat


@pytest.mark.parametrize("bootstrap", [True, False])
def test_ktd_equals_kalman_filter_on_linear_problem(bootstrap):
    R, N, gamma, var_obs = 3, 5, 0.9, 0.07
    g = torch.Generator().manual_seed(1)
    f = KalmanTD(R, N, gamma=gamma, var_obs=var_obs, weights="textbook", init_mean=0.5,
                 init_cov=2.0, dtype=F64)
    theta = np.full((R, N), 0.5)
    P = np.stack([2.0 * np.eye(N)] * R)
    for _ in range(200):
        a = torch.randint(0, N, (R,), generator=g)
        b = torch.randint(0, N, (R, 1), generator=g)  # M = 1: the max is the identity
        r = torch.randn(R, generator=g, dtype=F64)
        f.update(a, r, b if bootstrap else None)
        for i in range(R):
            h = np.zeros(N)
            h[a[i]] += 1.0
            if bootstrap:
                h[b[i, 0]] -= gamma
            theta[i], P[i] = numpy_kalman(P[i], theta[i], h, r[i].item(), var_obs)
    np.testing.assert_allclose(f.mean.numpy(), theta, atol=1e-6, rtol=0)
    np.testing.assert_allclose(f.cov.numpy(), P, atol=1e-6, rtol=0)
    assert int(f.steps) == 200


def test_code_weights_scale_the_linear_kalman_filter():
    # The code's weights sum to c0 = kappa/(n+kappa) + 2n/(2n+kappa) != 1, so on a linear
    # observation r_hat = c0 h theta, P_xr = c1 P h with c1 = 2(n+kappa)/(2n+kappa), and
    # P_r = c1 h P h + c0 (1 - c0)^2 (h theta)^2 + var_obs (the bias enters the spread).
    R, N, gamma, var_obs, kappa = 2, 4, 0.8, 0.07, 0.01
    c0 = kappa / (N + kappa) + 2 * N / (2 * N + kappa)
    c1 = 2 * (N + kappa) / (2 * N + kappa)
    assert c0 != pytest.approx(1.0, abs=1e-4)
    g = torch.Generator().manual_seed(2)
    f = KalmanTD(R, N, gamma=gamma, var_obs=var_obs, kappa=kappa, dtype=F64)
    theta, P = np.zeros((R, N)), np.stack([np.eye(N)] * R)
    for _ in range(100):
        a, b = torch.randint(0, N, (R,), generator=g), torch.randint(0, N, (R, 1), generator=g)
        r = torch.randn(R, generator=g, dtype=F64)
        f.update(a, r, b)
        for i in range(R):
            h = np.zeros(N)
            h[a[i]] += 1.0
            h[b[i, 0]] -= gamma
            p_r = c1 * h @ P[i] @ h + c0 * (1 - c0) ** 2 * (h @ theta[i]) ** 2 + var_obs
            K = c1 * P[i] @ h / p_r
            theta[i] = theta[i] + K * (r[i].item() - c0 * h @ theta[i])
            P[i] = P[i] - p_r * np.outer(K, K)
    np.testing.assert_allclose(f.mean.numpy(), theta, atol=1e-9, rtol=0)
    np.testing.assert_allclose(f.cov.numpy(), P, atol=1e-9, rtol=0)


@pytest.mark.parametrize("T", [2_500, pytest.param(10_000, marks=pytest.mark.slow)])
def test_ktd_covariance_stays_positive_definite(T):
    """Float32 over a long horizon (the full 10,000 steps in the slow suite)."""
    R, N = 64, 6
    g = torch.Generator().manual_seed(3)
    f = KalmanTD(R, N, gamma=0.9)  # code defaults, float32
    index = torch.randint(0, N, (T, R), generator=g)
    reward = torch.randn(T, R, generator=g)
    nxt = torch.arange(N).expand(R, N)
    for t in range(T):
        f.predict()
        f.update(index[t], reward[t], nxt)
        if t % 1250 == 1249:
            assert torch.allclose(f.cov, f.cov.transpose(-1, -2), atol=1e-6, rtol=0)
            assert torch.linalg.eigvalsh(f.cov.double()).min() > 0
            assert torch.isfinite(f.mean).all()
    assert int(f.steps) == T


def test_batched_filter_equals_loop_of_single_filters():
    R, N, T = 5, 4, 60
    g = torch.Generator().manual_seed(4)
    kw = dict(gamma=0.95, eta=0.01, dtype=F64)
    batched = KalmanTD(R, N, **kw)
    singles = [KalmanTD(1, N, **kw) for _ in range(R)]
    for _ in range(T):
        a = torch.randint(0, N, (R,), generator=g)
        nxt = torch.randint(0, N, (R, 3), generator=g)
        r = torch.randn(R, generator=g, dtype=F64)
        done = torch.rand(R, generator=g) < 0.2
        batched.predict()
        innov = batched.update(a, r, nxt, done)
        for i, s in enumerate(singles):
            s.predict()
            inn = s.update(a[i:i + 1], r[i:i + 1], nxt[i:i + 1], done[i:i + 1])
            torch.testing.assert_close(innov[i:i + 1], inn, atol=1e-12, rtol=0)
    loop_mean = torch.cat([s.mean for s in singles])
    torch.testing.assert_close(batched.mean, loop_mean, atol=1e-12, rtol=0)
    torch.testing.assert_close(batched.cov, torch.cat([s.cov for s in singles]), atol=1e-12, rtol=0)


@pytest.mark.parametrize("weights", ["code", "textbook"])
def test_single_update_matches_hand_computed_unscented_step(weights):
    theta = np.array([0.3, -0.2])
    P = np.array([[1.0, 0.2], [0.2, 0.5]])
    f = KalmanTD(1, 2, gamma=0.9, kappa=0.01, var_obs=0.07, weights=weights, dtype=F64)
    f.mean.copy_(torch.tensor(theta)[None])
    f.cov.copy_(torch.tensor(P)[None])
    innov = f.update(torch.tensor([0]), torch.tensor([1.0], dtype=F64), torch.tensor([[0, 1]]))
    m, C, d = numpy_unscented(theta, P, 0, [0, 1], 1.0, 0.9, 0.01, 0.07, weights)
    np.testing.assert_allclose(f.mean[0].numpy(), m, atol=1e-12)
    np.testing.assert_allclose(f.cov[0].numpy(), C, atol=1e-12)
    np.testing.assert_allclose(innov.item(), d, atol=1e-12)
    if weights == "code":  # the numbers, for the record (computed once with numpy_unscented)
        np.testing.assert_allclose(f.mean[0].numpy(), [2.29234871, -0.45857195], atol=1e-8)
        np.testing.assert_allclose(innov.item(), 1.21585605, atol=1e-8)


def test_single_update_hand_numbers_without_bootstrap():
    # N = 2, theta = 0, P = I, textbook weights, r = theta(0): P_r = 1 + 0.07, K = [1/1.07, 0].
    f = KalmanTD(1, 2, gamma=0.9, weights="textbook", dtype=F64)
    f.update(torch.tensor([0]), torch.tensor([2.14], dtype=F64))
    np.testing.assert_allclose(f.mean[0].numpy(), [2.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(f.cov[0].numpy(), [[1 - 1 / 1.07, 0.0], [0.0, 1.0]], atol=1e-12)


def test_multiplicative_and_additive_prediction_follow_their_formulas():
    P = torch.tensor([[[1.0, 0.3], [0.3, 0.8]]], dtype=F64)
    mult = KalmanTD(1, 2, gamma=0.9, eta=0.05, dtype=F64)
    add = KalmanTD(1, 2, gamma=0.9, eta=0.05, noise="additive", dtype=F64)
    for f in (mult, add):
        f.cov.copy_(P)
        f.predict()
    torch.testing.assert_close(mult.cov, P + 0.05 * P)
    torch.testing.assert_close(add.cov, P + 0.05 * torch.eye(2, dtype=F64))
    torch.testing.assert_close(mult.variances(), torch.tensor([[1.05, 0.84]], dtype=F64))


def test_terminated_step_uses_no_bootstrap_observation():
    R, N = 4, 3
    g = torch.Generator().manual_seed(5)
    a, r = torch.randint(0, N, (R,), generator=g), torch.randn(R, generator=g, dtype=F64)
    nxt = torch.arange(N).expand(R, N)
    done = torch.tensor([True, False, True, False])
    filters = [KalmanTD(R, N, gamma=0.9, init_mean=0.4, dtype=F64) for _ in range(3)]
    for f in filters:
        f.mean.copy_(torch.randn(R, N, generator=torch.Generator().manual_seed(6), dtype=F64))
    filters[0].update(a, r, nxt, done)
    filters[1].update(a, r)  # no bootstrap anywhere
    filters[2].update(a, r, nxt)  # bootstrap everywhere
    for i in range(R):
        ref = filters[1] if done[i] else filters[2]
        torch.testing.assert_close(filters[0].mean[i], ref.mean[i], atol=0, rtol=0)
        torch.testing.assert_close(filters[0].cov[i], ref.cov[i], atol=0, rtol=0)
    assert not torch.allclose(filters[1].mean, filters[2].mean)


def test_corrupted_covariance_raises_naming_run_and_update_count():
    f = KalmanTD(3, 2, gamma=0.9, dtype=F64)
    nxt = torch.arange(2).expand(3, 2)
    for _ in range(7):
        f.update(torch.tensor([0, 1, 0]), torch.ones(3, dtype=F64), nxt)
    f.cov[1] = -torch.eye(2, dtype=F64)
    with pytest.raises(FloatingPointError, match=r"run\(s\) \[1\] is not positive definite "
                       r"at steps=7 \(cholesky failed in update 8\)"):
        f.update(torch.tensor([0, 1, 0]), torch.ones(3, dtype=F64), nxt)
    assert int(f.steps) == 7  # the failed update changed nothing
    assert torch.equal(f.cov[1], -torch.eye(2, dtype=F64))


def test_repair_recovers_only_failing_runs():
    f = KalmanTD(3, 2, gamma=0.9, on_failure="repair", dtype=F64)
    f.cov[1] = -torch.eye(2, dtype=F64)
    f.cov[2] = torch.tensor([[1.0, 0.3], [0.3, 0.5]], dtype=F64)  # positive definite: untouched
    good = f.cov[[0, 2]].clone()
    with pytest.warns(RuntimeWarning, match=r"run\(s\) \[1\] was not positive definite"):
        L = f._cholesky()
    assert torch.equal(f.cov[[0, 2]], good)
    assert torch.linalg.eigvalsh(f.cov[1]).min() > 0
    torch.testing.assert_close(L @ L.transpose(-1, -2), f.cov)
    f.update(torch.tensor([0, 1, 0]), torch.ones(3, dtype=F64), torch.arange(2).expand(3, 2))
    assert torch.linalg.eigvalsh(f.cov).min() > 0 and int(f.steps) == 1


def test_repair_gives_up_on_nan_covariance():
    f = KalmanTD(2, 2, gamma=0.9, on_failure="repair", dtype=F64)
    f.cov[0, 0, 0] = float("nan")
    with pytest.raises(FloatingPointError, match=r"run\(s\) \[0\].*did not repair"):
        f.update(torch.tensor([0, 1]), torch.ones(2, dtype=F64))


@pytest.mark.parametrize("kwargs, name", [
    (dict(runs=0), "runs"), (dict(size=2.5), "size"), (dict(gamma=1.5), "gamma"),
    (dict(eta=-0.1), "eta"), (dict(var_obs=-1.0), "var_obs"), (dict(kappa=-3.0), "kappa"),
    (dict(noise="gaussian"), "noise"), (dict(weights="sigma"), "weights"),
    (dict(init_cov=0.0), "init_cov"), (dict(init_mean=float("nan")), "init_mean"),
    (dict(on_failure="skip"), "on_failure"), (dict(dtype=torch.long), "dtype"),
])
def test_constructor_validation_names_the_argument(kwargs, name):
    args = dict(runs=2, size=3, gamma=0.9) | kwargs
    with pytest.raises(ValueError, match=rf"KalmanTD: {name} must .*got"):
        KalmanTD(**args)


def test_var_obs_error_message_is_explicit():
    expected = r"^KalmanTD: var_obs must be a finite number > 0, got -1.0$"
    with pytest.raises(ValueError, match=expected):
        KalmanTD(2, 3, gamma=0.9, var_obs=-1.0)


@pytest.mark.parametrize("args, name", [
    ((torch.tensor([0, 1, 2]), torch.zeros(2)), "index"),  # wrong shape
    ((torch.tensor([0.0, 1.0]), torch.zeros(2)), "index"),  # wrong dtype
    ((torch.tensor([0, 3]), torch.zeros(2)), "index"),  # out of range
    ((torch.tensor([0, 1]), torch.zeros(2, dtype=torch.long)), "reward"),
    ((torch.tensor([0, 1]), torch.tensor([0.0, float("inf")])), "reward"),
    ((torch.tensor([0, 1]), torch.zeros(2), torch.arange(3)), "next_index"),
    ((torch.tensor([0, 1]), torch.zeros(2), torch.tensor([[0], [5]])), "next_index"),
    ((torch.tensor([0, 1]), torch.zeros(2), None, torch.tensor([1, 0])), "terminated"),
])
def test_update_validates_inputs(args, name):
    f = KalmanTD(2, 3, gamma=0.9)
    with pytest.raises(ValueError, match=rf"{name} must"):
        f.update(*args)
    assert int(f.steps) == 0


def test_reset_runs_reinitialises_only_masked_runs():
    f = KalmanTD(3, 2, gamma=0.9, init_mean=0.5, init_cov=2.0, dtype=F64)
    f.predict()
    f.update(torch.tensor([0, 1, 1]), torch.ones(3, dtype=F64), torch.arange(2).expand(3, 2))
    before_mean, before_cov = f.mean.clone(), f.cov.clone()
    f.reset_runs(torch.tensor([False, True, False]))
    assert torch.equal(f.mean[1], torch.full((2,), 0.5, dtype=F64))
    assert torch.equal(f.cov[1], 2.0 * torch.eye(2, dtype=F64))
    assert torch.equal(f.mean[[0, 2]], before_mean[[0, 2]])
    assert torch.equal(f.cov[[0, 2]], before_cov[[0, 2]])


def test_state_dict_holds_buffers_and_to_moves_them():
    f = KalmanTD(2, 3, gamma=0.9)
    f.update(torch.tensor([0, 2]), torch.ones(2), torch.arange(3).expand(2, 3))
    state = f.state_dict()
    assert set(state) == {"mean", "cov", "steps"}
    g = KalmanTD(2, 3, gamma=0.9)
    g.load_state_dict(state)
    assert torch.equal(g.mean, f.mean) and torch.equal(g.cov, f.cov) and int(g.steps) == 1
    f.to(torch.float64)
    assert f.mean.dtype == F64 and f.cov.dtype == F64 and f.steps.dtype == torch.long
    innov = f.update(torch.tensor([1, 0]), torch.ones(2, dtype=F64), torch.arange(3).expand(2, 3))
    assert innov.dtype == F64 and int(f.steps) == 2


def test_filter_draws_no_global_random_numbers():
    torch.manual_seed(0)
    before = torch.random.get_rng_state()
    f = KalmanTD(2, 3, gamma=0.9)
    f.predict()
    f.update(torch.tensor([0, 2]), torch.ones(2), torch.arange(3).expand(2, 3))
    assert torch.equal(torch.random.get_rng_state(), before)


def test_docstring_example_runs():
    result = doctest.testmod(ktd_module, extraglobs={"torch": torch})
    assert result.attempted > 0 and result.failed == 0
