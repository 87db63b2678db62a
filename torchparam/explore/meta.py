"""Meta-learning of beta and sigma from short- and long-term running averages of reward."""

from __future__ import annotations

import torch
from torch import Tensor

from torchparam.checks import Choice, Number, check_buffer, integer, register_hparams
from torchparam.errors import ConfigError
from torchparam.explore.base import (
    SIGMA_FLOOR,
    Decision,
    Exploration,
    ExplorationModule,
    Transition,
    check_clamp,
    derived,
    episodic_schedule,
    fill_missing_buffers,
)
from torchparam.functional import (
    LOGIT_CLAMP,
    affine_beta,
    boltzmann_logits,
    draw,
    epsilon_explore,
    epsilon_greedy_probs,
    linear_anneal,
    meta_update,
    run_index,
    sigmoid_width,
    width_shift,
)
from torchparam.spaces import ParamAction, ParamActionSpace

READINGS = ("integrated", "direct")
LONG_AVERAGES = ("r_bar", "r")
SIGNALS = ("step", "episode")
CHOICES = ("softmax", "epsilon")

#: The per-run hyper-parameters the meta explorers share: the averages' time constants, the meta
#: learning rate, F (b0, slope) and G (g, sigma_max, sigma_zero).
META_HPARAMS = {
    # time constants in steps: below 1 the average r += (x - r) / tau overshoots x, below 0.5 it diverges
    "tau1": Number(ge=1), "tau2": Number(ge=1), "mu": Number(ge=0), "b0": Number(), "slope": Number(ge=0),
    "g": Number(ge=0), "sigma_max": Number(gt=0), "sigma_zero": Number(gt=0),
}


#: The epsilon schedule's ends of ``choice="epsilon"``, per run.
EPSILON_HPARAMS = {"epsilon_initial": Number(ge=0, le=1), "epsilon_final": Number(ge=0, le=1)}


def check_choice(choice: str, random_params: bool) -> str:
    """The discrete choice of the meta explorers, and ``random_params``, which only ``choice=epsilon`` has.

    Raises:
        ConfigError: naming ``explorer.choice`` or ``explorer.random_params``, with what came.
    """
    Choice(CHOICES)("explorer.choice", choice)
    if not isinstance(random_params, bool):
        raise ConfigError(f"explorer.random_params must be true or false, got {random_params!r}")
    if random_params and choice != "epsilon":
        raise ConfigError("explorer.random_params draws the parameters of epsilon's random choices: it needs "
                          f"explorer.choice=epsilon, got explorer.choice={choice}")
    return choice


def act_epsilon_greedy(q: Tensor, theta: Tensor, sigma: Tensor, epsilon: Tensor, space: ParamActionSpace,
                       generator: torch.Generator | None, random_params: bool) -> Decision:
    """The decision of ``choice="epsilon"``: MP-DQN's epsilon-greedy choice of the action, its parameters drawn
    around the actor's ``theta [R, K, P]`` at the width ``sigma [R, K]`` of the chosen action (the meta-learned
    one), and with ``random_params`` uniform parameters on the random choices.

    Draws, in order: explore-or-not, the random action, the parameters' Gaussian, then (``random_params``) the
    uniform parameters. The recorded beta is inf: no softmax is in force (as ``explorer=epsilon_ou`` reports it).
    """
    runs, k, dev = q.shape[0], q.shape[1], q.device
    explore, random_action = epsilon_explore(epsilon.to(dev), k, generator)
    action = torch.where(explore, random_action, q.argmax(dim=1))
    center = theta[run_index(runs, dev), action]
    width = sigma.to(center.dtype).gather(1, action[:, None]).expand_as(center)
    param = space.gaussian(action, center, width, generator)
    if random_params:
        param = torch.where(explore[:, None], space.uniform_sample(action, generator), param)
    return Decision(ParamAction(action, param), epsilon_greedy_probs(q, epsilon), width,
                    torch.full((runs,), float("inf"), device=dev), center)


def check_readings(reading: str, long_average: str) -> None:
    """The two mode switches shared by the meta explorers."""
    Choice(READINGS)("explorer.reading", reading)
    Choice(LONG_AVERAGES)("explorer.long_average", long_average)


def check_width(sigma_max: Tensor, sigma_zero: Tensor) -> None:
    """G's relation, run by run: ``sigma_zero`` in ``(0, sigma_max]`` (G rises past its ceiling otherwise).

    Raises:
        ConfigError: naming ``explorer.sigma_zero``, the run and both values.
    """
    check_buffer("explorer.sigma_max", sigma_max, Number(gt=0))
    bad = ~((sigma_zero > 0) & (sigma_zero <= sigma_max))
    if bool(bad.any()):
        run = int(bad.nonzero()[0, 0])
        where = f" in run {run}" if sigma_zero.numel() > 1 else ""
        raise ConfigError(f"explorer.sigma_zero must lie in (0, explorer.sigma_max = {sigma_max[run].item()!r}], "
                          f"got {sigma_zero[run].item()!r}{where}")


class MetaExplorer(ExplorationModule):
    """Active exploration by meta-learning the inverse temperature beta and the width sigma.

    Khamassi & Tzafestas (2016), "Active exploration in parameterized reinforcement learning",
    eqs. 5-6, after the noiseless meta-learning of Schweighofer & Doya (2003). Per run, after every
    reward (``observe``; the authors' order: environment -> reward -> averages and m -> learning ->
    next decision, which uses the new m)::

        r_bar  += (r - r_bar) / tau1                     # short-term average (meta/r_short)
        r_bbar += (u - r_bbar) / tau2                    # long-term average  (meta/r_long)
                                                         #   u = r_bar (paper), or r (long_average="r")
        m      += mu (r_bar - r_bbar)                    # reading="integrated" (the authors' code)
        m       = mu (r_bar - r_bbar)                    # reading="direct" (the paper's eq. 6)
        beta    = max(0, slope * m + b0)                 # F: affine, floored at 0
        sigma   = sigma_max / (1 + (sigma_max / sigma_zero - 1) exp(g m))   # G, floored at 0.1

    so G(0) = sigma_zero; the authors' code is sigma_max = 20, sigma_zero = 1, i.e.
    ``20 / (1 + 19 exp(g m))``. All averages and m start at 0. A good run of rewards raises beta
    and narrows sigma; a drop lowers beta and widens sigma.

    The defaults (integrated reading, ``sigma_zero = 19.8``, ``g = 3``, ``tau1 = 3``, ``tau2 = 10``)
    come from a search on the difficult task with the paper's reward (``examples/meta_search.py``):
    that reward is never negative, so the integrator ``m = mu (tau2 - 1) r_bbar`` stays >= 0 and
    G(0) must sit near the ceiling for exploration to re-open when the engagement collapses (with
    the code's ``sigma_zero = 1``, sigma never exceeds 1). See ``conf/explorer/meta.yaml``.

    Beyond the paper, ``noise > 0`` adds the Schweighofer-Doya perturbation: a Gaussian
    ``n ~ N(0, noise^2)`` per run, drawn in :meth:`act` from the loop's generator and held for
    ``noise_hold`` decisions; beta and sigma use ``m + n``, and the integrated reading learns
    ``m += mu (r_bar - r_bbar) n`` (the perturbation that paid is kept). With the direct reading
    the noise only perturbs ``m``.

    Every number is an ``[R]`` buffer declared in ``HPARAMS`` (so a sweep may give each run its own
    value; the reading and the long-average input are the bool buffers ``integrated`` and
    ``filter_r``), and the state
    (``r_short``, ``r_long``, ``m``, ``perturbation``, ``noise_age``, ``steps``) lives in buffers.

    Args:
        runs: R.
        num_actions, num_params: K and P of the action space.
        reading: ``"direct"`` or ``"integrated"`` (see above).
        tau1, tau2: time constants (> 0, in steps) of the short and long averages.
        mu: meta learning rate (>= 0).
        b0: offset of F (beta at m = 0).
        slope: slope of F (>= 0).
        g: gain of G (>= 0).
        sigma_max: ceiling of G (> 0).
        sigma_zero: G(0), in ``(0, sigma_max]``.
        long_average: ``"r_bar"`` (the long average filters r_bar) or ``"r"`` (it filters r, the
            code's second variant).
        noise: standard deviation of the Schweighofer-Doya perturbation (>= 0; 0 disables it).
        noise_hold: decisions each perturbation is held (a positive integer).
        signal: ``"step"`` (every reward, the paper) or ``"episode"`` (each episode's return, above).
        clamp: upper bound on ``beta * Q`` (the authors' code uses 700); ``None`` disables it.
        choice: ``"softmax"`` (the paper: the discrete action from the Boltzmann softmax at beta) or
            ``"epsilon"`` (beyond the paper: MP-DQN's epsilon-greedy choice, epsilon falling linearly
            from ``epsilon_initial`` to ``epsilon_final`` over each run's first ``epsilon_episodes``
            episodes; beta is then not used, and only sigma is meta-learned). Either way the
            parameters are drawn around the actor's with the meta-learned sigma.
        epsilon_initial, epsilon_final: the epsilon schedule's ends, in [0, 1] (``choice="epsilon"``).
        epsilon_episodes: episodes of the schedule (>= 0; 0: ``epsilon_final`` from the start).
        random_params: with ``choice="epsilon"``, uniform parameters on the random choices
            (Hausknecht & Stone 2016, as ``explorer=epsilon_ou_uniform``) instead of the Gaussian.

    Raises:
        ConfigError: If a value is out of range (``clamp`` must be null or > 0); the message names the config key.

    >>> import torch
    >>> from torchparam.explore.base import Transition
    >>> from torchparam.spaces import ParamAction
    >>> ex = MetaExplorer(runs=1, num_actions=2, num_params=1, reading="integrated", tau1=2, tau2=4,
    ...                   mu=1.0, b0=2.0, g=1.0)
    >>> one, a = torch.ones(1, 1), ParamAction(torch.tensor([0]), torch.zeros(1, 1))
    >>> no = torch.tensor([False])
    >>> ex.observe(Transition(one, a, torch.tensor([1.0]), one, no, no))
    >>> ex.r_short.item(), ex.r_long.item(), ex.m.item()   # 1/2, (1/2)/4, 1/2 - 1/8
    (0.5, 0.125, 0.375)
    >>> round(ex(one, torch.zeros(1, 2)).beta.item(), 3)
    2.375
    """

    HPARAMS = {**META_HPARAMS, "noise": Number(ge=0), "noise_hold": Number(integer=True, ge=1), **EPSILON_HPARAMS}
    tau1: Tensor
    tau2: Tensor
    mu: Tensor
    b0: Tensor
    slope: Tensor
    g: Tensor
    sigma_max: Tensor
    sigma_zero: Tensor
    noise: Tensor
    noise_hold: Tensor
    epsilon_initial: Tensor
    epsilon_final: Tensor
    episodes: Tensor
    integrated: Tensor
    filter_r: Tensor
    episodic: Tensor
    episode_return: Tensor
    r_short: Tensor
    r_long: Tensor
    m: Tensor
    perturbation: Tensor
    noise_age: Tensor
    steps: Tensor

    def __init__(self, runs: int, num_actions: int, num_params: int, *, reading: str = "integrated",
                 tau1: float = 3.0, tau2: float = 10.0, mu: float = 0.2, b0: float = 5.0,
                 slope: float = 1.0, g: float = 3.0, sigma_max: float = 20.0, sigma_zero: float = 19.8,
                 long_average: str = "r_bar", noise: float = 0.0, noise_hold: int = 100,
                 signal: str = "step", clamp: float | None = LOGIT_CLAMP, choice: str = "softmax",
                 epsilon_initial: float = 1.0, epsilon_final: float = 0.01, epsilon_episodes: int = 1000,
                 random_params: bool = False):
        super().__init__()
        check_readings(reading, long_average)
        Choice(SIGNALS)("explorer.signal", signal)
        self.choice = check_choice(choice, random_params)
        self.clamp = check_clamp(clamp)
        register_hparams(self, runs, "explorer", tau1=tau1, tau2=tau2, mu=mu, b0=b0, slope=slope, g=g,
                         sigma_max=sigma_max, sigma_zero=sigma_zero, noise=noise, noise_hold=noise_hold,
                         epsilon_initial=epsilon_initial, epsilon_final=epsilon_final)
        self.epsilon_episodes = integer("explorer.epsilon_episodes", epsilon_episodes, ge=0)
        self.random_params = random_params
        self.register_buffer("episodes", torch.zeros(runs, dtype=torch.long))  # counted with choice=epsilon
        self.register_buffer("integrated", torch.full((runs,), reading == "integrated"))
        self.register_buffer("filter_r", torch.full((runs,), long_average == "r"))
        self.register_buffer("episodic", torch.full((runs,), signal == "episode"))
        for name in ("r_short", "r_long", "m", "perturbation", "episode_return"):
            self.register_buffer(name, torch.zeros(runs))
        self.register_buffer("noise_age", self.noise_hold.clone())  # draw at the first act
        self.register_buffer("steps", torch.zeros((), dtype=torch.long))
        self.num_actions, self.num_params = num_actions, num_params
        self.check_hparams()

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        """Checkpoints from before ``signal`` lack its two buffers: they read every step, with no return kept;
        those from before ``choice`` lack epsilon's: they keep the values built from the config."""
        fill_missing_buffers(self, state_dict, prefix, zero=("episodic", "episode_return", "episodes"),
                             kept=("epsilon_initial", "epsilon_final"))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def check_hparams(self) -> None:
        """Every hyper-parameter in range, run by run, and ``sigma_zero`` in ``(0, sigma_max]``."""
        super().check_hparams()
        check_width(self.sigma_max, self.sigma_zero)

    @property
    def noisy(self) -> bool:
        """Whether any run has the Schweighofer-Doya perturbation on."""
        return derived(self, "noisy", lambda noise: bool((noise > 0).any()), self.noise)

    def meta_parameter(self) -> Tensor:
        """The m that sets beta and sigma now, ``m + perturbation``, ``[R]``."""
        return self.m + self.perturbation

    def beta_now(self) -> Tensor:
        """F(m) = max(0, slope * m + b0), ``[R]``."""
        return affine_beta(self.meta_parameter(), self.slope, self.b0)

    def sigma_now(self, m: Tensor | None = None) -> Tensor:
        """G(m) = sigma_max / (1 + (sigma_max / sigma_zero - 1) exp(g m)), floored at 0.1, ``[R]``."""
        m = self.meta_parameter() if m is None else m
        shift = derived(self, "shift", width_shift, self.sigma_max, self.sigma_zero)
        return sigmoid_width(self.g * m, self.sigma_max, self.sigma_zero, shift).clamp(min=SIGMA_FLOOR)

    def episode_settings(self) -> list[tuple[str, str]]:
        kept = [("explorer.signal=episode", "the averages, which read each episode's return, would never move; "
                 "set explorer.signal=step")] if bool(self.episodic.any()) else []
        if self.choice == "epsilon":
            kept += episodic_schedule(self.epsilon_episodes, self.epsilon_initial, self.epsilon_final)
        return kept

    def epsilon_now(self) -> Tensor:
        """``[R]`` epsilon of the next decision with ``choice="epsilon"`` (linear in the episodes done)."""
        return linear_anneal(self.episodes, self.epsilon_episodes, self.epsilon_initial, self.epsilon_final)

    def forward(self, obs: Tensor, q: Tensor) -> Exploration:
        self.check_q(q)
        m = self.meta_parameter()
        sigma = self.sigma_now(m).view(-1, 1, 1).expand(-1, self.num_actions, self.num_params)
        if self.choice == "epsilon":  # beta is not in force: inf, as explorer=epsilon_ou reports it
            probs = epsilon_greedy_probs(q, self.epsilon_now())
            return Exploration(probs.log(), sigma, torch.full_like(m, float("inf")))
        beta = affine_beta(m, self.slope, self.b0)
        return Exploration(boltzmann_logits(q, beta, self.clamp), sigma, beta)

    @torch.no_grad()
    def act(self, obs: Tensor, q: Tensor, theta: Tensor, space: ParamActionSpace,
            generator: torch.Generator | None) -> Decision:
        """Renew the held perturbations that are due (only when ``noise > 0``), then sample."""
        self.check_q(q)  # before a perturbation is drawn
        if self.noisy:
            due = self.noise_age >= self.noise_hold
            normal = draw("normal", self.m.shape, generator, device=self.m.device, dtype=self.m.dtype)
            self.perturbation = torch.where(due, self.noise * normal, self.perturbation)
            self.noise_age = torch.where(due, torch.zeros_like(self.noise_age), self.noise_age) + 1
        if self.choice == "epsilon":
            sigma = self.sigma_now()[:, None].expand(-1, q.shape[1])
            return act_epsilon_greedy(q, theta, sigma, self.epsilon_now(), space, generator, self.random_params)
        return super().act(obs, q, theta, space, generator)

    @torch.no_grad()
    def observe(self, transition: Transition) -> None:
        """Update the running averages and the meta-parameter m from the reward just received."""
        r = transition.reward.to(self.r_short.dtype)
        if r.shape != self.r_short.shape:
            raise ValueError(f"explorer=meta: reward must have shape {list(self.r_short.shape)}, got {list(r.shape)}")
        # new tensors, not in-place updates: stats() hands them to the recorder without copies; a bool for
        # every run (when all runs agree) saves the selections
        filter_r = False if derived(self, "never_r", lambda f: not bool(f.any()), self.filter_r) else self.filter_r
        integrated = True if derived(self, "all_integrated", lambda i: bool(i.all()), self.integrated) \
            else self.integrated
        gain = torch.where(self.noise > 0, self.perturbation, torch.ones_like(self.m)) if self.noisy else None
        episodic = derived(self, "any_episodic", lambda e: bool(e.any()), self.episodic)
        if episodic:  # read the return of the episodes that end here; the other runs keep their averages
            total = self.episode_return + r
            done = transition.terminated | transition.truncated
            r = torch.where(self.episodic, total, r)
            reads = done | ~self.episodic
            self.episode_return = torch.where(self.episodic & ~done, total, torch.zeros_like(total))
        r_short, r_long, m = meta_update(r, self.r_short, self.r_long, self.m, self.tau1, self.tau2,
                                         self.mu, filter_r=filter_r, integrated=integrated, gain=gain)
        if episodic:
            r_short, r_long, m = (torch.where(reads, new, old) for new, old in
                                  ((r_short, self.r_short), (r_long, self.r_long), (m, self.m)))
        self.r_short, self.r_long, self.m = r_short, r_long, m
        if self.choice == "epsilon":
            self.episodes = self.episodes + (transition.terminated | transition.truncated).long()
        self.steps.add_(1)

    def stats(self) -> dict[str, Tensor]:
        out = {"meta/r_short": self.r_short, "meta/r_long": self.r_long, "meta/m": self.m}
        if self.choice == "epsilon":
            out["explore/epsilon"] = self.epsilon_now()
        if self.noisy:
            out["meta/noise"] = self.perturbation
        return out
