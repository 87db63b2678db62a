"""Kalman Q-learning exploration: uncertainty bonuses on the discrete choice, per-action widths."""

from __future__ import annotations

import torch
from torch import Tensor

from torchparam.checks import Number, check_fits_memory, integer, register_hparams
from torchparam.errors import ConfigError
from torchparam.explore.base import (
    SIGMA_FLOOR,
    Decision,
    Exploration,
    ExplorationModule,
    Transition,
    check_clamp,
    derived,
)
from torchparam.explore.meta import check_width
from torchparam.filters.ktd import KalmanTD
from torchparam.functional import LOGIT_CLAMP, boltzmann_logits, sigmoid_width, width_shift
from torchparam.spaces import ParamActionSpace


class KalmanExplorer(ExplorationModule):
    """Active exploration driven by the uncertainty of a Kalman temporal-difference filter.

    The comparison model of Khamassi & Tzafestas (2016), "Active exploration in parameterized
    reinforcement learning" (Kalman Q-learning of Geist & Pietquin 2010): a :class:`KalmanTD`
    filter over the Q-values replaces Q-learning for the discrete choice (the agent's own Q-head
    is ignored here), with the diagonal of its covariance P as exploration bonuses and as
    action-specific Gaussian widths::

        P(a)    proportional to exp(beta * (theta(a) + phi * P_aa))          (clamped at 700)
        sigma_a = sigma_max / (1 + (sigma_max / sigma_zero - 1) exp(-nu P_aa)), floored at 0.1

    (the authors' code: ``20 / (1 + 19 exp(-nu P_aa))``, nu about 650, phi 7 to 10). The critic and
    the actor stay those of the agent.

    The filter is predicted (``P += eta P``) once per decision: in :meth:`act`, before the softmax,
    or at the start of :meth:`observe` when no :meth:`act` came since the last correction
    (:meth:`forward` itself changes nothing). :meth:`observe` then corrects it with the executed
    action and the reward, ``r = theta(s, a) - gamma max_b theta(s', b)`` (no bootstrap where the
    transition terminated).

    States: with ``states=1`` (the paper's single-state task) the filter holds K values and the
    observation must be constant; with ``states=S > 1`` the observations must be one-hot vectors
    of length S (a tabular task): the filter holds S * K values, the entry of (s, a) being
    ``s * K + a`` with s the index of the 1.

    The explorer's own numbers (beta, phi, nu, sigma_max, sigma_zero) are ``[R]`` buffers; the
    filter's (gamma, eta, var_obs, kappa) are shared by all runs, as :class:`KalmanTD` takes them.
    The filter's mean and covariance are buffers of the submodule ``filter``.

    Args:
        runs: R.
        num_actions, num_params: K and P of the action space.
        gamma: the filter's discount (the config defaults it to the agent's).
        beta: inverse temperature (>= 0).
        phi: weight of the variance bonus (>= 0).
        nu: gain of the width sigmoid (>= 0).
        sigma_max: ceiling of the width (> 0).
        sigma_zero: width at P_aa = 0, in ``(0, sigma_max]``.
        eta, var_obs, kappa, noise, weights, init_mean, init_cov, on_failure: the filter's (see
            :class:`KalmanTD`).
        states: number of states S (1, or the length of one-hot observations).
        clamp: upper bound on the logits (the authors' code uses 700); ``None`` disables it.

    Raises:
        ConfigError: If a value is out of range, or the filters cannot fit in memory (``states``); the
            message names the config key.

    >>> import torch
    >>> ex = KalmanExplorer(runs=2, num_actions=3, num_params=1, gamma=0.9, beta=1.0, phi=10.0)
    >>> ex.filter.cov[:, 2, 2] = 2.0                     # more uncertain about a3
    >>> probs = ex(torch.ones(2, 1), torch.zeros(2, 3)).logits.softmax(-1)
    >>> bool((probs[:, 2] > probs[:, 0]).all())
    True
    """

    HPARAMS = {"beta": Number(ge=0), "phi": Number(ge=0), "nu": Number(ge=0), "sigma_max": Number(gt=0),
               "sigma_zero": Number(gt=0)}
    beta: Tensor
    phi: Tensor
    nu: Tensor
    sigma_max: Tensor
    sigma_zero: Tensor
    state: Tensor
    predicted: Tensor
    actions: Tensor

    def __init__(self, runs: int, num_actions: int, num_params: int, *, gamma: float = 0.9, beta: float = 50.0,
                 phi: float = 7.0, nu: float = 650.0, sigma_max: float = 20.0, sigma_zero: float = 1.0,
                 eta: float = 0.005, var_obs: float = 0.07, kappa: float = 0.01, noise: str = "multiplicative",
                 weights: str = "code", init_mean: float = 0.0, init_cov: float = 1.0, on_failure: str = "raise",
                 states: int = 1, clamp: float | None = LOGIT_CLAMP):
        super().__init__()
        states = integer("explorer.states", states, ge=1)
        self.clamp = check_clamp(clamp)
        register_hparams(self, runs, "explorer", beta=beta, phi=phi, nu=nu, sigma_max=sigma_max, sigma_zero=sigma_zero)
        check_width(self.sigma_max, self.sigma_zero)  # before the filter's tables are allocated
        size = states * num_actions
        check_fits_memory("explorer.states", states, KalmanTD.table_bytes(runs, size),
                          f"the Kalman filters of {runs} runs over {states} states x {num_actions} actions "
                          f"({size} values: covariance and sigma points)")
        try:
            self.filter = KalmanTD(runs, states * num_actions, gamma=gamma, eta=eta, var_obs=var_obs, kappa=kappa,
                                   noise=noise, weights=weights, init_mean=init_mean, init_cov=init_cov,
                                   on_failure=on_failure)
        except ValueError as err:  # name the config key: "KalmanTD: eta must ..." -> "explorer.eta must ..."
            raise ConfigError(str(err).replace("KalmanTD: ", "explorer.", 1)) from None
        self.register_buffer("state", torch.zeros(runs, dtype=torch.long))  # the last state reached (for stats)
        self.register_buffer("predicted", torch.zeros((), dtype=torch.bool))  # predicted since the last correction
        self.register_buffer("actions", torch.arange(num_actions), persistent=False)
        self.num_actions, self.num_params, self.states = num_actions, num_params, states
        self.check_hparams()

    def check_hparams(self) -> None:
        """Every hyper-parameter in range, run by run, and ``sigma_zero`` in ``(0, sigma_max]``."""
        super().check_hparams()
        check_width(self.sigma_max, self.sigma_zero)

    def state_of(self, obs: Tensor) -> Tensor:
        """The state index ``[R]`` of observations ``[R, S]`` (0 for the single-state task).

        Raises:
            ConfigError: If ``states > 1`` and the observations are not one-hot vectors of length S
                (``explorer.states`` does not fit the task).
            ValueError: If ``obs`` is not ``[R, S]``.
        """
        if obs.ndim != 2 or obs.shape[0] != self.state.shape[0]:
            raise ValueError(f"explorer=kalman: obs must be [R={self.state.shape[0]}, S], got {list(obs.shape)}")
        if self.states == 1:
            return torch.zeros_like(self.state)
        onehot = obs.shape[1] == self.states and bool(((obs == 0) | (obs == 1)).all() & (obs.sum(1) == 1).all())
        if not onehot:
            raise ConfigError(f"explorer.states={self.states} needs one-hot observations of length {self.states}, "
                              f"got shape {list(obs.shape)} with values other than one 1 per row")
        return obs.argmax(dim=1)

    def _entries(self, state: Tensor) -> Tensor:
        """Filter entries ``[R, K]`` of every action in ``state`` [R]."""
        return state[:, None] * self.num_actions + self.actions

    def values(self, state: Tensor) -> tuple[Tensor, Tensor]:
        """The filter's mean and variance of every action in ``state`` [R], each ``[R, K]``.

        With ``states=1`` these are views of the filter's state, which its next update overwrites.
        """
        if self.states == 1:
            return self.filter.mean, self.filter.cov.diagonal(dim1=-2, dim2=-1)
        idx = self._entries(state)
        return self.filter.mean.gather(1, idx), self.filter.cov.diagonal(dim1=-2, dim2=-1).gather(1, idx)

    def widths(self, variance: Tensor) -> Tensor:
        """sigma_a = sigma_max / (1 + (sigma_max / sigma_zero - 1) exp(-nu P_aa)), floored, ``[R, K]``."""
        shift = derived(self, "shift", width_shift, self.sigma_max, self.sigma_zero)
        width = sigmoid_width(-self.nu[:, None] * variance, self.sigma_max, self.sigma_zero, shift)
        return width.clamp(min=SIGMA_FLOOR)

    def forward(self, obs: Tensor, q: Tensor) -> Exploration:
        self.check_q(q)  # the filter ignores q, but a q of another task means the filter was built for another
        mean, var = self.values(self.state_of(obs))
        logits = boltzmann_logits(mean + self.phi[:, None] * var, self.beta, self.clamp)
        sigma = self.widths(var).unsqueeze(-1).expand(-1, -1, self.num_params)
        return Exploration(logits, sigma, self.beta)

    @torch.no_grad()
    def predict(self) -> None:
        """Add the filter's evolution noise, once per decision (a second call before observe does nothing)."""
        known = self._was_predicted()
        if known is None:  # after a load or a move: decide on the device
            self.filter.predict(where=~self.predicted)
        elif not known:
            self.filter.predict()
        self._set_predicted(True)

    def _set_predicted(self, value: bool) -> None:
        self.predicted.fill_(value)
        known: tuple[Tensor | None, int | None, bool]
        if torch.compiler.is_compiling():  # a compiled step always predicts in act and corrects in observe
            known = (None, None, value)
        else:
            known = (self.predicted, self.predicted._version, value)
        self._predicted_known = known

    def _was_predicted(self) -> bool | None:
        """The ``predicted`` buffer as this process last wrote it, or None if it was loaded or moved since."""
        buf, version, value = getattr(self, "_predicted_known", (None, None, None))
        if torch.compiler.is_compiling():
            return value
        return value if buf is self.predicted and version == self.predicted._version else None

    @torch.no_grad()
    def act(self, obs: Tensor, q: Tensor, theta: Tensor, space: ParamActionSpace,
            generator: torch.Generator | None) -> Decision:
        """Predict the filter, then sample from the bonus softmax and the per-action widths."""
        self.check_q(q)
        self.state_of(obs)  # refuse observations the filter cannot index before changing anything
        self.predict()
        return super().act(obs, q, theta, space, generator)

    @torch.no_grad()
    def observe(self, transition: Transition) -> None:
        """Correct the filter with the executed action and its reward."""
        if self.states == 1 and transition.obs is not transition.next_obs \
                and not torch.equal(transition.obs, transition.next_obs):
            raise ConfigError(f"explorer.states=1 needs a constant observation (a single state), but obs and "
                              f"next_obs differ; explorer=kalman is tabular: on one-hot observations set "
                              f"explorer.states to their length ({transition.obs.shape[-1]} here), and a task with "
                              f"continuous observations needs another explorer")
        self.predict()
        reward, terminated = transition.reward.to(self.filter.mean.dtype), transition.terminated.bool()
        try:
            if self.states == 1:  # the entries are the actions; the next state's values are all of them
                self.state_of(transition.obs)
                self.filter.update(transition.action.action.long(), reward, next_index="all", terminated=terminated,
                                   check=False)
            else:
                state, next_state = self.state_of(transition.obs), self.state_of(transition.next_obs)
                index = state * self.num_actions + transition.action.action.long()
                self.filter.update(index, reward, next_index=self._entries(next_state), terminated=terminated,
                                   check=False)
                self.state.copy_(next_state)  # for stats: the values of the state reached
        except FloatingPointError as error:  # the filter speaks of its keyword; here it is a config key
            if "on_failure='repair'" not in str(error):
                raise
            raise FloatingPointError(f"{error} (explorer.on_failure=repair on the command line)") from None
        self._set_predicted(False)

    def stats(self) -> dict[str, Tensor]:
        mean, var = self.values(self.state)
        return {"ktd/q": mean.clone(), "ktd/cov_diag": var.clone(), "ktd/sigma": self.widths(var)}
