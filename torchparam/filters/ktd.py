"""Batched Kalman temporal-difference filter (unscented, max inside the sigma points)."""

from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor, nn

from torchparam.checks import Choice, check_fits_memory, integer, number

_REPAIR_TRIES = 12  # jitter goes scale * 1e-8, 1e-7, ..., 1e3
NOISES = ("multiplicative", "additive")
WEIGHTS = ("code", "textbook")
ON_FAILURE = ("raise", "repair")


class KalmanTD(nn.Module):
    """R independent Kalman temporal-difference filters over N values, advanced in lockstep.

    Kalman Q-learning from Geist & Pietquin (2010), "Kalman temporal differences", Journal of
    Artificial Intelligence Research 39. The values theta [R, N] with covariance P [R, N, N]
    follow a random walk and are observed through
    ``r = theta(index) - gamma * max_m theta(next_index_m)`` (``r = theta(index)`` without
    bootstrap). The nonlinear observation goes through an unscented transform with n = N:
    sigma points ``X0 = theta``, ``X(+-j) = theta +- L[:, j]`` with ``L = chol((n + kappa) P)``,
    and the max is taken inside every sigma point.

    Weights: ``weights="code"`` (the authors' code) uses ``w0 = kappa / (n + kappa)`` and
    ``wj = 1 / (2n + kappa)``; these do NOT sum to one exactly (the sum is
    ``kappa / (n + kappa) + 2n / (2n + kappa)``), so even for a linear observation the predicted
    reward is scaled by that sum and the variances by ``2(n + kappa) / (2n + kappa)``.
    ``weights="textbook"`` uses ``wj = 1 / (2(n + kappa))``, which sums to one and makes the
    filter an exact Kalman filter when the observation is linear.

    A covariance whose Cholesky factorisation fails is never skipped: with
    ``on_failure="raise"`` a ``FloatingPointError`` names the runs and ``steps``; with
    ``on_failure="repair"`` only the failing runs are symmetrised and given a diagonal jitter
    ``scale * 10**k`` (``scale`` the mean absolute diagonal, ``k = -8, ..., 3``) until the
    factorisation succeeds, and a ``RuntimeWarning`` names them; if no jitter works (e.g. NaN
    entries), ``FloatingPointError`` is raised.

    Buffers: ``mean`` [R, N], ``cov`` [R, N, N] and ``steps`` (0-dim long, the number of
    completed updates). The filter is deterministic; it draws no random numbers.

    Args:
        runs: Number of independent runs R.
        size: Number of values N (K actions, or S * K for tabular tasks).
        gamma: Discount factor in [0, 1].
        eta: Evolution noise (>= 0) added by ``predict``.
        var_obs: Observation noise variance (> 0).
        kappa: Unscented-transform spread; ``size + kappa`` must be > 0.
        noise: ``"multiplicative"`` (P <- P + eta P, the authors' code) or ``"additive"``
            (P <- P + eta I).
        weights: ``"code"`` or ``"textbook"`` sigma-point weights (see above).
        init_mean: Initial value of every entry of theta.
        init_cov: Initial covariance scale (> 0): P = init_cov * I.
        on_failure: ``"raise"`` or ``"repair"`` when the Cholesky factorisation fails.
        dtype: Floating dtype of the buffers.
        device: Device of the buffers.

    Raises:
        ConfigError: (a ``ValueError``) If an argument is out of range, or the filters cannot fit in
            memory; the message names it.

    Example:
        >>> ktd = KalmanTD(runs=2, size=3, gamma=0.9)
        >>> ktd.predict()
        >>> innovation = ktd.update(torch.tensor([0, 2]), torch.tensor([1.0, 0.0]),
        ...                         next_index=torch.arange(3).expand(2, 3))
        >>> innovation.shape, ktd.variances().shape, int(ktd.steps)
        (torch.Size([2]), torch.Size([2, 3]), 1)
    """

    mean: Tensor
    cov: Tensor
    steps: Tensor
    point_weights: Tensor

    def __init__(self, runs: int, size: int, *, gamma: float, eta: float = 0.005,
                 var_obs: float = 0.07, kappa: float = 0.01, noise: str = "multiplicative",
                 weights: str = "code", init_mean: float = 0.0, init_cov: float = 1.0,
                 on_failure: str = "raise", dtype: torch.dtype = torch.float32,
                 device: torch.device | str | None = None) -> None:
        super().__init__()
        runs, size = integer("KalmanTD: runs", runs, ge=1), integer("KalmanTD: size", size, ge=1)
        number("KalmanTD: gamma", gamma, ge=0, le=1)
        number("KalmanTD: eta", eta, ge=0)
        number("KalmanTD: var_obs", var_obs, gt=0)
        number("KalmanTD: kappa", kappa, gt=-size)  # n + kappa > 0
        number("KalmanTD: init_mean", init_mean)
        number("KalmanTD: init_cov", init_cov, gt=0)
        Choice(NOISES)("KalmanTD: noise", noise)
        Choice(WEIGHTS)("KalmanTD: weights", weights)
        Choice(ON_FAILURE)("KalmanTD: on_failure", on_failure)
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise ValueError(f"KalmanTD: dtype must be a floating torch.dtype, got {dtype!r}")
        check_fits_memory("KalmanTD: size", size, self.table_bytes(runs, size, dtype.itemsize),
                          f"{runs} filters over {size} values (covariance and sigma points)")
        self.runs, self.size = runs, size
        self.gamma, self.eta, self.var_obs = float(gamma), float(eta), float(var_obs)
        self.kappa = float(kappa)
        self.noise, self.weights, self.on_failure = noise, weights, on_failure
        self.init_mean, self.init_cov = float(init_mean), float(init_cov)
        eye = torch.eye(size, dtype=dtype, device=device)
        self.register_buffer("mean", torch.full((runs, size), self.init_mean, dtype=dtype,
                                                device=device))
        self.register_buffer("cov", (self.init_cov * eye).expand(runs, size, size).clone())
        self.register_buffer("steps", torch.zeros((), dtype=torch.long, device=device))
        self.register_buffer("point_weights", self.sigma_weights(), persistent=False)  # they never change

    @staticmethod
    def table_bytes(runs: int, size: int, itemsize: int = 4) -> int:
        """Bytes of the filters' tables and of the largest temporaries of an update.

        The mean ``[R, N]``, the covariance and its Cholesky factor ``[R, N, N]`` each, and the sigma
        points and their offsets ``[R, 2N + 1, N]`` each: ``R N (6N + 3)`` numbers.
        """
        return runs * size * (6 * size + 3) * itemsize

    def sigma_weights(self) -> Tensor:
        """Weights of the 2N + 1 sigma points, [2N + 1], in the order X0, X(+j), X(-j)."""
        n, k = self.size, self.kappa
        wj = 1.0 / (2 * n + k) if self.weights == "code" else 1.0 / (2 * (n + k))
        w = torch.full((2 * n + 1,), wj, dtype=self.mean.dtype, device=self.mean.device)
        w[0] = k / (n + k)
        return w

    def predict(self, where: Tensor | None = None) -> None:
        """Add the evolution noise: P <- P + eta P (multiplicative) or P <- P + eta I (additive).

        Args:
            where: a 0-dim bool tensor: add the noise only if it is true, decided on the device
                (no host synchronisation).
        """
        if self.noise == "multiplicative":
            self.cov.mul_(1.0 + self.eta if where is None else torch.where(where, 1.0 + self.eta, 1.0))
        else:
            self.cov.diagonal(dim1=-2, dim2=-1).add_(self.eta if where is None else torch.where(where, self.eta, 0.0))

    def variances(self) -> Tensor:
        """Return the diagonal of the covariance, [R, N]."""
        return self.cov.diagonal(dim1=-2, dim2=-1).clone()

    @torch.no_grad()
    def reset_runs(self, mask: Tensor) -> None:
        """Re-initialise mean and covariance of the runs where ``mask`` [R] (bool) is True."""
        _check_tensor("mask", mask, (self.runs,), self.mean.device, kind="bool")
        eye = torch.eye(self.size, dtype=self.cov.dtype, device=self.cov.device)
        self.mean.masked_fill_(mask[:, None], self.init_mean)
        self.cov.copy_(torch.where(mask[:, None, None], self.init_cov * eye, self.cov))

    @torch.no_grad()
    def update(self, index: Tensor, reward: Tensor, next_index: Tensor | str | None = None,
               terminated: Tensor | None = None, check: bool = True) -> Tensor:
        """Condition every run on one observed reward.

        Args:
            index: [R] integer, the observed entry of theta in each run, in [0, N).
            reward: [R] floating, the observed rewards.
            next_index: [R, M] integer or None, the entries the max is taken over (the next
                state's values); ``"all"``: the max over all N values (a single-state task).
                None: no bootstrap, the observation is theta(index).
            terminated: [R] bool or None; where True, no bootstrap for that run.
            check: validate the inputs (shapes, dtypes, devices, index ranges, finite rewards),
                which synchronises with the device; callers that build valid inputs pass False.

        Returns:
            The innovation ``reward - r_hat``, [R].

        Raises:
            ValueError: If ``check`` and an input has the wrong shape, dtype, device or range, or a
                reward is not finite.
            FloatingPointError: If a covariance is not positive definite and
                ``on_failure="raise"`` (or repair failed); the message names runs and ``steps``.
        """
        R, N, dt = self.runs, self.size, self.mean.dtype
        if check:
            self._check_update(index, reward, next_index, terminated)
        L = self._cholesky() * math.sqrt(N + self.kappa)  # chol((n + kappa) P)
        LT = L.transpose(-1, -2)  # row j = column j of L
        D = torch.cat([self.mean.new_zeros(R, 1, N), LT, -LT], dim=1)  # [R, 2N+1, N]
        X = self.mean[:, None, :] + D
        S = X.shape[1]
        r_sig = X.gather(2, index.long().view(R, 1, 1).expand(R, S, 1)).squeeze(2)  # [R, 2N+1]
        if next_index is not None:
            if isinstance(next_index, str):
                boot = self.gamma * X.amax(dim=2)
            else:
                nxt = next_index.long()[:, None, :].expand(R, S, next_index.shape[1])
                boot = self.gamma * X.gather(2, nxt).amax(dim=2)
            if terminated is not None:
                boot = torch.where(terminated[:, None], torch.zeros_like(boot), boot)
            r_sig = r_sig - boot
        w = self.point_weights
        r_hat = r_sig @ w  # [R]
        dr = r_sig - r_hat[:, None]
        p_r = (dr * dr) @ w + self.var_obs  # [R]
        p_xr = torch.einsum("s,rsn,rs->rn", w, D, dr)  # [R, N]
        gain = p_xr / p_r[:, None]
        innovation = reward.to(dt) - r_hat
        self.mean.add_(gain * innovation[:, None])
        self.cov.sub_(p_r[:, None, None] * gain[:, :, None] * gain[:, None, :])
        self.cov = (self.cov + self.cov.transpose(-1, -2)).mul_(0.5)
        self.steps.add_(1)
        return innovation

    def _check_update(self, index: Tensor, reward: Tensor, next_index: Tensor | str | None,
                      terminated: Tensor | None) -> None:
        R, N, dev = self.runs, self.size, self.mean.device
        _check_tensor("index", index, (R,), dev, kind="int", high=N)
        _check_tensor("reward", reward, (R,), dev, kind="float")
        if not bool(torch.isfinite(reward).all()):
            raise ValueError(f"KalmanTD.update: reward must be finite, got {reward.tolist()}")
        if isinstance(next_index, str):
            if next_index != "all":
                raise ValueError(f"KalmanTD.update: next_index must be a tensor, 'all' or None, got {next_index!r}")
        elif next_index is not None:
            if next_index.dim() != 2 or next_index.shape[1] < 1:
                raise ValueError(f"KalmanTD.update: next_index must have shape [R={R}, M>=1], "
                                 f"got {tuple(next_index.shape)}")
            _check_tensor("next_index", next_index, (R, next_index.shape[1]), dev, kind="int",
                          high=N)
        if terminated is not None:
            _check_tensor("terminated", terminated, (R,), dev, kind="bool")

    def _cholesky(self) -> Tensor:
        """Lower Cholesky factor of P, [R, N, N], raising or repairing failing runs.

        Whether any factorisation failed is read on the host: the filter's one synchronisation per update.
        """
        L, info = torch.linalg.cholesky_ex(self.cov)
        if torch.compiler.is_compiling():  # no host synchronisation in a compiled step: failed runs turn NaN,
            if self.on_failure == "repair":  # which the loop's finite guard reports
                raise FloatingPointError("KalmanTD: on_failure='repair' cannot run in a compiled step")
            return torch.where((info == 0)[:, None, None], L, torch.full_like(L, math.nan))
        if not bool(info.any()):
            return L
        bad = info != 0
        runs = bad.nonzero().flatten().tolist()
        steps = int(self.steps)
        where = f"at steps={steps} (cholesky failed in update {steps + 1})"
        if self.on_failure == "raise":
            raise FloatingPointError(
                f"KalmanTD: covariance of run(s) {runs} is not positive definite {where}; "
                "use on_failure='repair' to add a diagonal jitter instead")
        P = 0.5 * (self.cov + self.cov.transpose(-1, -2))
        diag = P.diagonal(dim1=-2, dim2=-1)
        scale = diag.abs().mean(dim=-1)
        scale = torch.where(torch.isfinite(scale) & (scale > 0), scale, torch.ones_like(scale))
        eye = torch.eye(self.size, dtype=P.dtype, device=P.device)
        fixed = torch.where(bad[:, None, None], P, self.cov)
        for k in range(_REPAIR_TRIES):
            trial = fixed + (bad * scale * 10.0 ** (k - 8))[:, None, None] * eye
            L, info = torch.linalg.cholesky_ex(trial)
            if not bool((info != 0).any()):
                self.cov.copy_(trial)
                warnings.warn(f"KalmanTD: covariance of run(s) {runs} was not positive definite "
                              f"{where}; repaired with diagonal jitter {10.0 ** (k - 8):g} x "
                              "mean |diag|", RuntimeWarning, stacklevel=3)
                return L
        raise FloatingPointError(
            f"KalmanTD: covariance of run(s) {(info != 0).nonzero().flatten().tolist()} is not "
            f"positive definite {where}, and {_REPAIR_TRIES} diagonal jitters did not repair it")


def _check_tensor(name: str, t: Tensor, shape: tuple, device: torch.device, *, kind: str,
                  high: int | None = None) -> None:
    """Check an input's type, shape, dtype kind ("int", "float", "bool"), device and range."""
    if not isinstance(t, Tensor):
        raise ValueError(f"KalmanTD: {name} must be a torch.Tensor, got {type(t).__name__}")
    if tuple(t.shape) != tuple(shape):
        raise ValueError(f"KalmanTD: {name} must have shape {list(shape)}, got {list(t.shape)}")
    ok = {"int": not t.dtype.is_floating_point and not t.dtype.is_complex and t.dtype != torch.bool,
          "float": t.dtype.is_floating_point, "bool": t.dtype == torch.bool}[kind]
    if not ok:
        raise ValueError(f"KalmanTD: {name} must have a {kind} dtype, got {t.dtype}")
    if t.device != device:
        raise ValueError(f"KalmanTD: {name} must be on {device}, got {t.device}")
    if high is not None and t.numel() and (int(t.min()) < 0 or int(t.max()) >= high):
        raise ValueError(f"KalmanTD: {name} must lie in [0, {high}), got values in "
                         f"[{int(t.min())}, {int(t.max())}]")
