"""State-specific meta-learning of beta(s) and sigma(s, a): the meta explorer with one memory per state."""

from __future__ import annotations

import torch
from torch import Tensor

from torchparam.checks import Choice, Number, check_fits_memory, integer, register_hparams
from torchparam.errors import ConfigError
from torchparam.explore.base import (
    SIGMA_FLOOR,
    Decision,
    Exploration,
    ExplorationModule,
    Transition,
    check_clamp,
    episodic_schedule,
    fill_missing_buffers,
)
from torchparam.explore.meta import (
    EPSILON_HPARAMS,
    META_HPARAMS,
    act_epsilon_greedy,
    check_choice,
    check_readings,
    check_width,
)
from torchparam.functional import (
    LOGIT_CLAMP,
    affine_beta,
    boltzmann_logits,
    epsilon_greedy_probs,
    linear_anneal,
    meta_update,
    sigmoid_width,
)
from torchparam.spaces import ParamActionSpace

STATE_IDS = ("auto", "onehot", "hash", "table")
# odd 64-bit multipliers (as signed int64) of the observation hash
_MIX = (-7046029254386353131, -4658895280553007687, 6364136223846793005)


def observation_hash(obs: Tensor, resolution: float) -> Tensor:
    """A 64-bit hash ``[R]`` of each row of ``obs`` quantised to multiples of ``resolution``.

    Rows that round to the same grid cell get the same hash; different cells collide with
    probability about 2^-64. Deterministic (integer arithmetic on int64, wrapping).
    """
    cells = torch.round(obs.double() / resolution).long()
    dims = torch.arange(cells.shape[1], device=obs.device, dtype=torch.long)
    h = (cells * (dims * 2 + 1)) * _MIX[0]  # position-dependent odd weights
    h = h ^ (h >> 29)
    h = h * _MIX[1]
    acc = torch.zeros(cells.shape[0], dtype=torch.long, device=obs.device)
    for j in range(cells.shape[1]):  # order-dependent combination
        acc = (acc ^ h[:, j]) * _MIX[2] + j
        acc = acc ^ (acc >> 31)
    return acc


class MetaStateExplorer(ExplorationModule):
    """Meta-learned exploration with running averages and a meta-parameter per state (and per state-action).

    Beyond Khamassi & Tzafestas (2016), "Active exploration in parameterized reinforcement
    learning": the group's later multi-state work keeps one (r_bar, r_bbar, m) per state for the
    inverse temperature beta(s), and one per state-action for the width sigma(s, a). Each step
    updates only the memories of the state visited (and of the action executed there) with the
    rules of :class:`~torchparam.explore.meta.MetaExplorer`::

        r_bar[s]  += (r - r_bar[s]) / tau1          r_bbar[s] += (u - r_bbar[s]) / tau2   (u = r_bar[s] or r)
        m[s]      += mu (r_bar[s] - r_bbar[s])      (reading="integrated"; "direct": m[s] = mu (...))
        the same with r_bar[s, a], r_bbar[s, a], m[s, a] for the executed action a
        beta(s)    = max(0, slope * m[s] + b0)
        sigma(s,a) = sigma_max / (1 + (sigma_max / sigma_zero - 1) exp(g m[s, a])), floored at 0.1

    With ``sigma_per_action=False``, sigma(s) uses m[s] for every action. With one state and
    ``sigma_per_action=False`` the explorer equals :class:`MetaExplorer` (without its noise).

    The state of an observation (``state_id``):

    - ``"onehot"``: observations are one-hot vectors of length <= ``states``; s is the index of the 1.
    - ``"hash"``: observations are quantised to multiples of ``resolution`` and hashed
      (:func:`observation_hash`); s = hash mod ``states``. Different cells may share a memory
      (with S cells and N memories, about S^2 / (2N) colliding pairs): choose ``states`` well above
      the number of contexts.
    - ``"table"``: a learned context id: the quantised observation's hash is looked up in a
      table of the cells seen so far, per run; a new cell takes the next free memory, in order of
      first visit, so distinct cells never share a memory until all ``states`` are taken (later
      cells then fall back to hash mod ``states``). The table (``keys``, ``used``) is in buffers.
    - ``"auto"``: ``onehot`` when every run's observation at the step is one-hot, otherwise ``table`` for all
      of them (the decision is per step, not per row, so that one step never mixes the two kinds of id; a task
      whose observations are one-hot only at some steps should name its ``state_id``).

    Args:
        runs: R.
        num_actions, num_params: K and P of the action space.
        states: number of memories S (>= 1).
        state_id: ``"auto"``, ``"onehot"``, ``"hash"`` or ``"table"``.
        resolution: quantisation step of ``hash`` and ``table`` (> 0).
        sigma_per_action: one memory per state-action for sigma (else per state).
        reading, tau1, tau2, mu, b0, slope, g, sigma_max, sigma_zero, long_average, clamp: as in
            :class:`~torchparam.explore.meta.MetaExplorer`.
        choice, epsilon_initial, epsilon_final, epsilon_episodes, random_params: as in
            :class:`~torchparam.explore.meta.MetaExplorer`: ``choice="epsilon"`` (beyond the paper) chooses the
            action epsilon-greedily, epsilon falling over each run's first ``epsilon_episodes`` episodes, and
            draws its parameters at sigma(s, a) of the chosen action; beta(s) is then not used.

    Raises:
        ConfigError: If a value is out of range, or the tables cannot fit in memory; the message names the key.
        ConfigError: (at a step) observations that do not fit ``state_id`` and ``states``.

    >>> import torch
    >>> from torchparam.explore.base import Transition
    >>> from torchparam.spaces import ParamAction
    >>> ex = MetaStateExplorer(runs=1, num_actions=2, num_params=1, states=3, reading="integrated",
    ...                        tau1=2, tau2=4, mu=1.0, b0=2.0, g=1.0)
    >>> s1, a = torch.tensor([[0.0, 1.0, 0.0]]), ParamAction(torch.tensor([0]), torch.zeros(1, 1))
    >>> no = torch.tensor([False])
    >>> ex.observe(Transition(s1, a, torch.tensor([1.0]), s1, no, no))
    >>> ex.m[0].tolist()                      # only state 1 learned
    [0.0, 0.375, 0.0]
    >>> round(ex(s1, torch.zeros(1, 2)).beta.item(), 3), ex(torch.eye(3)[:1], torch.zeros(1, 2)).beta.item()
    (2.375, 2.0)
    """

    HPARAMS = {**META_HPARAMS, **EPSILON_HPARAMS}
    tau1: Tensor
    tau2: Tensor
    mu: Tensor
    b0: Tensor
    slope: Tensor
    g: Tensor
    sigma_max: Tensor
    sigma_zero: Tensor
    epsilon_initial: Tensor
    epsilon_final: Tensor
    episodes: Tensor
    integrated: Tensor
    filter_r: Tensor
    r_short: Tensor
    r_long: Tensor
    m: Tensor
    r_short_sa: Tensor
    r_long_sa: Tensor
    m_sa: Tensor
    keys: Tensor
    used: Tensor
    state: Tensor
    visits: Tensor

    def __init__(self, runs: int, num_actions: int, num_params: int, *, states: int = 16, state_id: str = "auto",
                 resolution: float = 1e-3, sigma_per_action: bool = True, reading: str = "direct",
                 tau1: float = 10.0, tau2: float = 50.0, mu: float = 0.2, b0: float = 5.0, slope: float = 1.0,
                 g: float = 100.0, sigma_max: float = 20.0, sigma_zero: float = 1.0, long_average: str = "r_bar",
                 clamp: float | None = LOGIT_CLAMP, choice: str = "softmax", epsilon_initial: float = 1.0,
                 epsilon_final: float = 0.01, epsilon_episodes: int = 1000, random_params: bool = False):
        super().__init__()
        states = integer("explorer.states", states, ge=1)
        Choice(STATE_IDS)("explorer.state_id", state_id)
        resolution = Number(gt=0)("explorer.resolution", resolution)
        check_readings(reading, long_average)
        self.choice, self.random_params = check_choice(choice, random_params), random_params
        self.epsilon_episodes = integer("explorer.epsilon_episodes", epsilon_episodes, ge=0)
        self.clamp = check_clamp(clamp)
        if not isinstance(sigma_per_action, bool):
            raise ConfigError(f"explorer.sigma_per_action must be true or false, got {sigma_per_action!r}")
        check_fits_memory("explorer.states", states, self.table_bytes(runs, states, num_actions),
                          f"the memories of {runs} runs x {states} states x {num_actions} actions")
        register_hparams(self, runs, "explorer", tau1=tau1, tau2=tau2, mu=mu, b0=b0, slope=slope, g=g,
                         sigma_max=sigma_max, sigma_zero=sigma_zero, epsilon_initial=epsilon_initial,
                         epsilon_final=epsilon_final)
        self.register_buffer("episodes", torch.zeros(runs, dtype=torch.long))  # counted with choice=epsilon
        self.register_buffer("integrated", torch.full((runs,), reading == "integrated"))
        self.register_buffer("filter_r", torch.full((runs,), long_average == "r"))
        for name in ("r_short", "r_long", "m"):  # per state: beta(s)
            self.register_buffer(name, torch.zeros(runs, states))
        for name in ("r_short_sa", "r_long_sa", "m_sa"):  # per state-action: sigma(s, a)
            self.register_buffer(name, torch.zeros(runs, states, num_actions))
        self.register_buffer("keys", torch.zeros(runs, states, dtype=torch.long))  # the table of state_id="table"
        self.register_buffer("used", torch.zeros(runs, states, dtype=torch.bool))
        self.register_buffer("state", torch.zeros(runs, dtype=torch.long))  # the last state visited (for logs)
        self.register_buffer("visits", torch.zeros(runs, states))
        self.num_actions, self.num_params, self.states = num_actions, num_params, states
        self.state_id, self.resolution, self.sigma_per_action = state_id, resolution, sigma_per_action
        self.check_hparams()

    @staticmethod
    def table_bytes(runs: int, states: int, num_actions: int) -> int:
        """Bytes of the per-state tables and of the ``[R, S]`` temporaries of a table lookup.

        Per run and state: 4 float32 (averages, m, visits), the int64 key and bool flag of
        ``state_id="table"``, 12 bytes of lookup temporaries, and 3 float32 per action.
        """
        return runs * states * (4 * 4 + 8 + 1 + 12 + 3 * 4 * num_actions)

    def check_hparams(self) -> None:
        """Every hyper-parameter in range, run by run, and ``sigma_zero`` in ``(0, sigma_max]``."""
        super().check_hparams()
        check_width(self.sigma_max, self.sigma_zero)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        """Checkpoints from before ``choice`` lack epsilon's buffers: they keep the config's values, 0 episodes."""
        fill_missing_buffers(self, state_dict, prefix, zero=("episodes",), kept=("epsilon_initial", "epsilon_final"))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def episode_settings(self) -> list[tuple[str, str]]:
        if self.choice != "epsilon":
            return []
        return episodic_schedule(self.epsilon_episodes, self.epsilon_initial, self.epsilon_final)

    def epsilon_now(self) -> Tensor:
        """``[R]`` epsilon of the next decision with ``choice="epsilon"`` (linear in the episodes done)."""
        return linear_anneal(self.episodes, self.epsilon_episodes, self.epsilon_initial, self.epsilon_final)

    # ---- which state ---------------------------------------------------------------------------
    def state_of(self, obs: Tensor, learn: bool = False) -> Tensor:
        """The memory index ``[R]`` of each run's observation (``learn``: enter new cells in the table).

        Raises:
            ConfigError: observations that ``state_id`` and ``states`` cannot index.
        """
        runs = self.state.shape[0]
        if obs.ndim != 2 or obs.shape[0] != runs:
            raise ConfigError(f"explorer=meta_state: obs must be [R={runs}, D], got {list(obs.shape)}")
        onehot = ((obs == 0) | (obs == 1)).all(1) & (obs.sum(1) == 1)
        if self.state_id == "onehot" or (self.state_id == "auto" and bool(onehot.all())):
            if not bool(onehot.all()) or obs.shape[1] > self.states:
                raise ConfigError(
                    f"explorer=meta_state with state_id={self.state_id} needs one-hot observations of length <= "
                    f"explorer.states = {self.states}, got shape {list(obs.shape)}"
                    + ("" if bool(onehot.all()) else " with rows that are not one-hot"))
            return obs.argmax(dim=1)
        key = observation_hash(obs, self.resolution)
        fallback = torch.remainder(key, self.states)
        if self.state_id == "hash":
            return fallback
        match = self.used & (self.keys == key[:, None])
        found = match.any(1)
        if learn:
            free = ~self.used
            new = ~found & free.any(1)
            slot = free.float().argmax(1)  # the first free memory
            if bool(new.any()):
                rows = torch.nonzero(new).squeeze(1)
                self.keys[rows, slot[rows]] = key[rows]
                self.used[rows, slot[rows]] = True
                match = self.used & (self.keys == key[:, None])
                found = match.any(1)
        return torch.where(found, match.float().argmax(1), fallback)

    # ---- beta and sigma ------------------------------------------------------------------------
    def beta_of(self, state: Tensor) -> Tensor:
        """beta(s) = max(0, slope * m[s] + b0), ``[R]``."""
        return affine_beta(self.m.gather(1, state[:, None]).squeeze(1), self.slope, self.b0)

    def sigma_of(self, state: Tensor) -> Tensor:
        """sigma(s, a) for every action, ``[R, K]`` (floored at 0.1)."""
        if self.sigma_per_action:
            m = self.m_sa[torch.arange(state.shape[0], device=state.device), state]
        else:
            m = self.m.gather(1, state[:, None]).expand(-1, self.num_actions)
        return sigmoid_width(self.g[:, None] * m, self.sigma_max, self.sigma_zero).clamp(min=SIGMA_FLOOR)

    def forward(self, obs: Tensor, q: Tensor) -> Exploration:
        self.check_q(q)
        state = self.state_of(obs)
        sigma = self.sigma_of(state).unsqueeze(-1).expand(-1, -1, self.num_params)
        if self.choice == "epsilon":  # beta(s) is not in force: inf, as explorer=epsilon_ou reports it
            probs = epsilon_greedy_probs(q, self.epsilon_now())
            return Exploration(probs.log(), sigma, torch.full_like(self.r_short[:, 0], float("inf")))
        beta = self.beta_of(state)
        return Exploration(boltzmann_logits(q, beta, self.clamp), sigma, beta)

    @torch.no_grad()
    def act(self, obs: Tensor, q: Tensor, theta: Tensor, space: ParamActionSpace,
            generator: torch.Generator | None) -> Decision:
        """Enter a new observation cell in the table (``state_id="table"``/``"auto"``), then sample."""
        self.check_q(q)  # before the table changes
        self.state.copy_(self.state_of(obs, learn=True))
        if self.choice == "epsilon":
            return act_epsilon_greedy(q, theta, self.sigma_of(self.state), self.epsilon_now(), space, generator,
                                      self.random_params)
        return super().act(obs, q, theta, space, generator)

    # ---- learning ----------------------------------------------------------------------------
    @torch.no_grad()
    def observe(self, transition: Transition) -> None:
        """Update the averages and meta-parameters of the state visited (and of the action executed there)."""
        r = transition.reward.to(self.r_short.dtype)
        runs = self.state.shape[0]
        if r.shape != (runs,):
            raise ValueError(f"explorer=meta_state: reward must have shape [{runs}], got {list(r.shape)}")
        s = self.state_of(transition.obs, learn=True)
        a = transition.action.action.to(s.device)
        rows = torch.arange(runs, device=s.device)
        self.state.copy_(s)
        self.visits[rows, s] += 1
        for short, long, meta, index in ((self.r_short, self.r_long, self.m, (rows, s)),
                                         (self.r_short_sa, self.r_long_sa, self.m_sa, (rows, s, a))):
            short[index], long[index], meta[index] = meta_update(
                r, short[index], long[index], meta[index], self.tau1, self.tau2, self.mu, filter_r=self.filter_r,
                integrated=self.integrated)
        if self.choice == "epsilon":
            self.episodes += (transition.terminated | transition.truncated).to(self.episodes.device).long()

    def stats(self) -> dict[str, Tensor]:
        rows = torch.arange(self.state.shape[0], device=self.state.device)
        s = self.state
        out = {"meta/state": s.to(self.m.dtype), "meta/m": self.m[rows, s].clone(),
               "meta/r_short": self.r_short[rows, s].clone(), "meta/r_long": self.r_long[rows, s].clone(),
               "meta/states_used": (self.visits > 0).sum(1).to(self.m.dtype)}
        if self.choice == "epsilon":
            out["explore/epsilon"] = self.epsilon_now()
        return out
