"""The multi-pass P-DQN learner on a run axis: Q(s, k, x_k), an actor x(s), replay, target networks, Adam."""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any, Literal

import torch
from torch import Tensor, nn

from torchparam.checks import choice, integer, interval, number
from torchparam.errors import ConfigError
from torchparam.learners.exploration import EpsilonOU
from torchparam.learners.networks import MultiPassQ, ParamActor, clip_per_run_, layer_sizes, polyak_update
from torchparam.learners.replay import Batch, Experience, PrioritizedRunReplay, RunReplay
from torchparam.learners.targets import bootstrapped_target, cacla_direction, invert_gradients, mixed_target
from torchparam.spaces import ParamAction, ParamActionSpace

ACTOR_RULES = ("pdqn", "cacla")
OPTIMIZERS = ("adam", "sgd")
TARGET_UPDATES = ("polyak", "hard")


class PDQNLearner(nn.Module):
    """Multi-pass P-DQN (Bester, James & Konidaris 2019, "Multi-Pass Q-Networks for Deep Reinforcement
    Learning with Parameterised Action Spaces"; P-DQN: Xiong et al. 2018) for R independent runs at once.

    Every network, buffer, optimiser state and random draw carries the run axis: R seeds learn in
    lockstep in one process and never share a weight. The parts:

    - **Q-head** :class:`~torchparam.learners.networks.MultiPassQ`: Q(s, k, x_k), K passes, pass k sees
      only x_k (``multipass=False``: P-DQN's single pass on all parameters);
    - **actor** :class:`~torchparam.learners.networks.ParamActor`: x(s) for all actions; trained to ascend
      ``sum_k Q(s, k, x(s))`` with MP-DQN's inverting gradients for the bounds (``actor_rule="pdqn"``),
      or toward executed parameters whose target beat Q(s, k, x_k(s)), scaled by that advantage
      (``actor_rule="cacla"``); with ``actor_search=M``, also toward the best of M parameters drawn
      uniformly in the bounds, where Q says it beats the actor's own (amortized maximisation, Van de
      Wiele et al. 2020): a gradient alone stalls where Q has several peaks in x, as Goal's shots
      to either side of the keeper give it;
    - **replay** :class:`~torchparam.learners.replay.RunReplay` (``[R, capacity, ...]``), **targets**
      ``r + gamma^m max_k Q'(s_m, k, x'(s_m))`` over n-step windows, mixed with the Monte-Carlo return
      by ``beta`` (MP-DQN's ``pdqn_nstep``);
    - **target networks** for the Q-head and the actor, Polyak-averaged (``tau_q``, ``tau_actor``) or
      copied every ``target_period`` updates;
    - **exploration** :class:`~torchparam.learners.exploration.EpsilonOU`.

    Updates: each loss is the sum over runs of every run's own mean loss, differentiated with
    ``torch.autograd.grad``; the gradients are clipped per run (``clip_grad``, the norm of each run's
    slice) and handed to one ``torch.optim`` optimiser per network. One optimiser over the batched
    ``[R, ...]`` parameters is R independent optimisers, because Adam's and SGD's updates are
    elementwise (their moments are per entry, and every entry belongs to one run); the shared step
    count is the same for all runs anyway, since they update in lockstep.

    **Shared mode** (``shared=True``): the R runs are R copies of the environment feeding *one*
    learner (as A3C's or Ape-X's actors feed theirs): one Q-head, one actor, one optimiser; each copy
    keeps its own replay stream (so n-step windows and Monte-Carlo returns stay within its own
    episodes) and its own exploration, and every minibatch pools ``ceil(batch_size / R)``
    transitions of each stream. R copies then collect R transitions per update.

    Defaults are MP-DQN's Platform settings (``run_platform_pdqn.py``): gamma 0.9, batch 128, replay
    10,000, learning from 500 transitions, one update per step, Adam at 1e-3 (Q) and 1e-4 (actor),
    tau 0.1 (Q) and 0.001 (actor), gradient clipping at 10, inverting gradients, hidden layers (128,)
    of ReLU, the actor's output layer initialised N(0, 1e-4^2), observations as they come (``obs_low`` and
    ``obs_high`` scale them to [-1, 1]), epsilon 1 -> 0.01 over 1,000 episodes, OU sigma 1e-4.

    Args:
        runs: R.
        obs_dim: S.
        space: the action space (K actions, bounds ``[K, P]``; MP-DQN scales every parameter to [-1, 1]).
        param_sizes: how many of the P slots each action uses (default: all P); the all-actions
            parameter vector x has ``sum(param_sizes)`` entries.
        hidden, actor_hidden: hidden layers of the Q-head and of the actor.
        activation: of both networks.
        multipass: MP-DQN's multi-pass Q (else P-DQN's single pass).
        gamma: discount.
        batch_size: transitions per run per update.
        replay_capacity: transitions kept per run.
        learning_starts: transitions stored before the first update (at least ``batch_size`` are needed).
        updates_per_step: updates per :meth:`update` call.
        update_every: make them on every n-th call only (1: every step, as MP-DQN; 2 halves the cost
            of learning, the slowest part of a deep run on a CPU).
        n_step: n of the n-step targets (1: one-step).
        beta: weight of the Monte-Carlo return in the target (0: bootstrapped only).
        lr_q, lr_actor: learning rates.
        lr_final_factor: None keeps both rates fixed; a number f moves both linearly to f times their
            starting value between update ``lr_decay_start`` and ``lr_decay_start + lr_decay_updates``, then
            holds them there: a deep policy that is still moving at the end of its budget is the one reported,
            and a smaller late step may let Q and the actor settle instead of drifting off a policy that worked
            (on Goal it cost more than it kept: docs/BENCHMARKS.md).
        lr_decay_start, lr_decay_updates: where that fall starts and how long it lasts, in updates
            (counted in checkpoints, so a resumed run continues the schedule).
        optimizer: ``adam`` or ``sgd``.
        loss: ``mse`` (MP-DQN) or ``huber``.
        target_update: ``polyak`` (``tau_q``, ``tau_actor``) or ``hard`` (copies every ``target_period`` updates).
        clip_grad: per-run gradient norm bound (0: none).
        actor_rule: ``pdqn`` or ``cacla``.
        actor_search: M > 0 adds to the actor's ascent, per minibatch state and action k,
            ``max(A, 0) * (c_k - x_k(s)) / B`` with ``c_k`` the best under ``Q(s, k, .)`` of M draws in k's
            bounds (uniform, or ``search_sigma``'s) and ``A = Q(s, k, c_k) - Q(s, k, x_k(s))`` (0: none, MP-DQN).
            It costs M extra multi-pass Q evaluations per minibatch state (single pass: K M; see
            :meth:`search_direction`).
        search_sigma: None draws uniformly in the bounds; a number draws around the actor's own parameters,
            ``x + sigma N(0, 1)`` clipped into them (in the networks' units: [-1, 1] with ``rescale``), so that
            the search climbs Q where the replay has data instead of chasing its errors far from it.
        search_uniform: with ``search_sigma``, the last U of the M draws are uniform in the bounds instead,
            so the search still sees the far parameters a local draw never reaches (Goal's touchline
            starts, whose winning plans kick back across the pitch); 0: all M around the actor.
        search_weight: factor on the search's direction in the actor's ascent. Where Q is locally linear
            with slope g, the gradient term is about g and the search's about g * |c - x|^2, so with draws
            of width sigma the search weighs about sigma^2 of the gradient: a weight of 1 / sigma^2 puts
            the two on a par.
        twin_q: a second Q-head and target, trained on the same minibatches; targets bootstrap from the
            smaller of the two target values of each action and the search ranks its draws by the smaller
            of the two heads (TD3's clipped double Q, Fujimoto et al. 2018): an actor that maximises one
            head also maximises its errors, and a head that bootstraps from them overestimates. Acting,
            the actor's gradient and the greedy policy use the first head.
        target_noise: TD3's target policy smoothing (Fujimoto et al. 2018): the target's parameters are
            ``x'(s') + clip(target_noise N(0, 1), -target_noise_clip, target_noise_clip)``, clipped into the
            bounds (networks' units), so a target values a neighbourhood of the actor's parameters and not a
            narrow peak of Q's errors (0: none, MP-DQN).
        target_noise_clip: the bound on each coordinate of that noise.
        target_noise_final: None keeps ``target_noise`` throughout; a number moves it linearly to this
            value over the first ``target_noise_updates`` updates and keeps it there: smoothing guards the
            early search against Q's narrow overestimates, and later averages away the precise parameters
            that the trained policy needs (Goal's dribbles).
        target_noise_updates: the length of that schedule, in updates (counted in checkpoints).
        value_bounds: ``(low, high)``: the bootstrapped value ``max_k Q'(s', k, x'(s'))`` is clamped into it
            before it enters a target (the learner's units: rewards times the agent's ``reward_scale``), so a
            Q-head whose errors climb above any return the task pays cannot feed them back into its own
            targets (None: no clamp, MP-DQN). On Goal scaled by 1/50 no return exceeds 1 (a goal).
        inverting_gradients: scale the actor's ascent directions by the distance to the bound they
            move toward (else they are used as they are).
        obs_low, obs_high: bounds of the observations, mapped to [-1, 1] (None: used as they come).
        epsilon_initial, epsilon_final, epsilon_episodes, ou_theta, ou_sigma, random_params: see
            :class:`~torchparam.learners.exploration.EpsilonOU`.
        shared: one learner fed by the R environment copies (else R independent learners).
        prioritized: proportional prioritized replay
            (:class:`~torchparam.learners.replay.PrioritizedRunReplay`) instead of uniform.
        priority_alpha, priority_beta: its skew and importance-sampling exponent (Schaul et al.: 0.6, 0.4).
        generator: source of the initial weights.

    >>> space = ParamActionSpace.uniform(3, 1, -1.0, 1.0)
    >>> agent = PDQNLearner(2, 9, space, hidden=(16,), actor_hidden=(16,))
    >>> act = agent.act(torch.zeros(2, 9), torch.Generator().manual_seed(0))
    >>> act.action.shape, act.param.shape
    (torch.Size([2]), torch.Size([2, 1]))
    """

    owner: Tensor
    slot_index: Tensor
    slot_used: Tensor
    param_low: Tensor
    param_high: Tensor
    pad_value: Tensor
    last_params: Tensor
    obs_scale: Tensor | None
    obs_shift: Tensor | None

    def __init__(self, runs: int, obs_dim: int, space: ParamActionSpace, *, param_sizes: Sequence[int] | None = None,
                 hidden: Sequence[int] = (128,), actor_hidden: Sequence[int] = (128,), activation: str = "relu",
                 multipass: bool = True, gamma: float = 0.9, batch_size: int = 128, replay_capacity: int = 10_000,
                 learning_starts: int = 500, updates_per_step: int = 1, update_every: int = 1, n_step: int = 1,
                 beta: float = 0.0,
                 lr_q: float = 1e-3, lr_actor: float = 1e-4, lr_final_factor: float | None = None,
                 lr_decay_start: int = 0, lr_decay_updates: int = 0, optimizer: Literal["adam", "sgd"] = "adam",
                 loss: Literal["mse", "huber"] = "mse", target_update: Literal["polyak", "hard"] = "polyak",
                 tau_q: float = 0.1, tau_actor: float = 0.001, target_period: int = 1000, clip_grad: float = 10.0,
                 actor_rule: Literal["pdqn", "cacla"] = "pdqn", actor_search: int = 0,
                 search_sigma: float | None = None, search_weight: float = 1.0, search_uniform: int = 0,
                 twin_q: bool = False,
                 target_noise: float = 0.0, target_noise_clip: float = 0.5,
                 target_noise_final: float | None = None, target_noise_updates: int = 0,
                 value_bounds: Sequence[float] | None = None, inverting_gradients: bool = True,
                 obs_low: Tensor | None = None, obs_high: Tensor | None = None, epsilon_initial: float = 1.0,
                 epsilon_final: float = 0.01, epsilon_episodes: int = 1000, ou_theta: float = 0.15,
                 ou_sigma: float = 1e-4, random_params: bool = False, shared: bool = False,
                 prioritized: bool = False, priority_alpha: float = 0.6, priority_beta: float = 0.4,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.runs = integer("runs", runs, ge=1)
        if not isinstance(shared, bool):
            raise ConfigError(f"shared must be true or false, got {shared!r}")
        self.shared = shared
        #: how many sets of weights: R independent learners, or one fed by R environment copies
        self.nets = 1 if shared else runs
        self.obs_dim = integer("obs_dim", obs_dim, ge=1)
        if not isinstance(space, ParamActionSpace) or space.grid is not None:
            got = (f"a grid of {space.grid.shape[-1]} points" if isinstance(space, ParamActionSpace)
                   else type(space).__name__)
            raise ConfigError(f"PDQNLearner (agent=pdqn) needs continuous parameters (on the paper's task: "
                              f"env.params=continuous), got {got}")
        k, p = space.num_actions, space.num_params
        sizes = [p] * k if param_sizes is None else [integer(f"param_sizes[{i}]", s, ge=0, le=p)
                                                     for i, s in enumerate(param_sizes)]
        if len(sizes) != k or sum(sizes) == 0:
            raise ConfigError(f"param_sizes must give {k} sizes (one per action) with a positive sum, got {sizes}")
        self.space, self.param_sizes, self.num_actions = space, sizes, k
        self.gamma = number("gamma", gamma, ge=0, le=1)
        hidden, actor_hidden = layer_sizes("hidden", hidden), layer_sizes("actor_hidden", actor_hidden)
        integer("replay_capacity", replay_capacity, ge=1)
        # checked even when unused (prioritized=false), so that a bad value is not silently kept in the config
        number("priority_alpha", priority_alpha, ge=0)
        number("priority_beta", priority_beta, ge=0, le=1)
        self.batch_size = integer("batch_size", batch_size, ge=1)
        self.learning_starts = max(integer("learning_starts", learning_starts, ge=0), self.batch_size)
        if replay_capacity < self.learning_starts:  # the replay would never hold enough to start: no update ever
            raise ConfigError(f"replay_capacity must be at least max(learning_starts, batch_size) = "
                             f"{self.learning_starts} (transitions stored before the first update), "
                             f"got {replay_capacity}")
        self.updates_per_step = integer("updates_per_step", updates_per_step, ge=0)
        self.update_every = integer("update_every", update_every, ge=1)
        self.beta = number("beta", beta, ge=0, le=1)
        self.loss = choice("loss", loss, ("mse", "huber"))
        self.target_update = choice("target_update", target_update, TARGET_UPDATES)
        self.tau_q = number("tau_q", tau_q, gt=0, le=1)
        self.tau_actor = number("tau_actor", tau_actor, gt=0, le=1)
        self.target_period = integer("target_period", target_period, ge=1)
        self.clip_grad = number("clip_grad", clip_grad, ge=0)
        self.actor_rule = choice("actor_rule", actor_rule, ACTOR_RULES)
        self.actor_search = integer("actor_search", actor_search, ge=0)
        self.search_sigma = None if search_sigma is None else number("search_sigma", search_sigma, gt=0)
        self.search_weight = number("search_weight", search_weight, gt=0)
        self.search_uniform = integer("search_uniform", search_uniform, ge=0)
        if self.search_uniform and (self.search_sigma is None or self.search_uniform > self.actor_search):
            raise ConfigError(f"search_uniform: expected 0, or at most actor_search ({self.actor_search}) with "
                              f"search_sigma set (search_sigma={self.search_sigma}), got {self.search_uniform}")
        self.target_noise = number("target_noise", target_noise, ge=0)
        self.target_noise_clip = number("target_noise_clip", target_noise_clip, gt=0)
        self.target_noise_final = (None if target_noise_final is None
                                   else number("target_noise_final", target_noise_final, ge=0))
        self.target_noise_updates = integer("target_noise_updates", target_noise_updates, ge=0)
        if self.target_noise_final is not None and self.target_noise_updates < 1:
            raise ConfigError("target_noise_updates: expected a positive number of updates with target_noise_final "
                              f"set (target_noise_final={self.target_noise_final}), got {self.target_noise_updates}")
        if self.target_noise == 0 and self.target_noise_final:  # `agent.target_noise=0` on a preset with a schedule
            raise ConfigError(f"target_noise_final: the schedule starts from target_noise, which is 0; expected null "
                              f"for no smoothing (agent.target_noise_final=null), got {self.target_noise_final}")
        self.value_bounds = None if value_bounds is None else interval("value_bounds", value_bounds)
        self.inverting_gradients, self.multipass = bool(inverting_gradients), bool(multipass)
        if not isinstance(twin_q, bool):
            raise ConfigError(f"twin_q must be true or false, got {twin_q!r}")

        # the all-actions parameter vector: action k owns slots offset_k .. offset_k + size_k
        width = sum(sizes)
        offsets = [sum(sizes[:i]) for i in range(k)]
        owner = torch.zeros(k, width)
        slot_index = torch.zeros(k, p, dtype=torch.long)  # env slot j of action k <- vector entry
        slot_used = torch.zeros(k, p, dtype=torch.bool)
        low, high = torch.zeros(width), torch.zeros(width)
        for a in range(k):
            for j in range(sizes[a]):
                owner[a, offsets[a] + j] = 1.0
                slot_index[a, j], slot_used[a, j] = offsets[a] + j, True
                low[offsets[a] + j], high[offsets[a] + j] = space.low[a, j], space.high[a, j]
        self.register_buffer("owner", owner)
        self.register_buffer("slot_index", slot_index)
        self.register_buffer("slot_used", slot_used)
        self.register_buffer("param_low", low)
        self.register_buffer("param_high", high)
        self.register_buffer("pad_value", ((space.low + space.high) / 2).float())
        if (obs_low is None) != (obs_high is None):
            raise ConfigError("obs_low and obs_high must be given together")
        if obs_low is not None:
            lo = torch.as_tensor(obs_low, dtype=torch.float32).reshape(obs_dim)
            hi = torch.as_tensor(obs_high, dtype=torch.float32).reshape(obs_dim)
            if not bool(torch.isfinite(lo).all() & torch.isfinite(hi).all()):
                raise ConfigError(f"obs_low and obs_high must be finite, got {lo.tolist()} and {hi.tolist()}")
            if not bool((hi > lo).all()):
                i = int((hi <= lo).nonzero()[0, 0])
                raise ConfigError(f"obs_high must exceed obs_low in every entry, got obs_low[{i}] = {lo[i].item()} "
                                  f"and obs_high[{i}] = {hi[i].item()}")
            self.register_buffer("obs_scale", 2.0 / (hi - lo))
            self.register_buffer("obs_shift", -1.0 - lo * 2.0 / (hi - lo))
        else:
            self.obs_scale = self.obs_shift = None

        nets = self.nets
        self.q = MultiPassQ(nets, obs_dim, sizes, hidden=hidden, activation=activation, generator=generator)
        self.actor = ParamActor(nets, obs_dim, width, hidden=actor_hidden, activation=activation, generator=generator)
        self.q_target, self.actor_target = copy.deepcopy(self.q), copy.deepcopy(self.actor)
        self.q2: MultiPassQ | None = None
        self.q2_target: MultiPassQ | None = None
        if twin_q:  # drawn after the first heads, so that twin_q=false keeps every earlier run's weights
            self.q2 = MultiPassQ(nets, obs_dim, sizes, hidden=hidden, activation=activation, generator=generator)
            self.q2_target = copy.deepcopy(self.q2)
        for target_net in (self.q_target, self.actor_target, self.q2_target):
            for p_ in () if target_net is None else target_net.parameters():
                p_.requires_grad_(False)
        opt = choice("optimizer", optimizer, OPTIMIZERS)
        lr_q, lr_actor = number("lr_q", lr_q, gt=0), number("lr_actor", lr_actor, gt=0)
        self.lr_q, self.lr_actor = lr_q, lr_actor
        self.lr_final_factor = None if lr_final_factor is None else number("lr_final_factor", lr_final_factor, ge=0)
        self.lr_decay_start = integer("lr_decay_start", lr_decay_start, ge=0)
        self.lr_decay_updates = integer("lr_decay_updates", lr_decay_updates, ge=0)
        if self.lr_final_factor is not None and self.lr_decay_updates < 1:
            raise ConfigError("lr_decay_updates: expected a positive number of updates with lr_final_factor set "
                              f"(lr_final_factor={self.lr_final_factor}), got {self.lr_decay_updates}")
        make = ((lambda ps, lr: torch.optim.Adam(ps, lr=lr, foreach=True)) if opt == "adam"
                else (lambda ps, lr: torch.optim.SGD(ps, lr=lr, foreach=True)))
        self.q_optimizer = make(list(self.q.parameters()), lr_q)
        self.actor_optimizer = make(list(self.actor.parameters()), lr_actor)
        self.q2_optimizer = None if self.q2 is None else make(list(self.q2.parameters()), lr_q)
        if not isinstance(prioritized, bool):
            raise ConfigError(f"prioritized must be true or false, got {prioritized!r}")
        memory: dict[str, Any] = dict(obs_dim=obs_dim, param_width=width, gamma=self.gamma, n_step=n_step)
        self.replay = (PrioritizedRunReplay(runs, replay_capacity, alpha=priority_alpha, beta=priority_beta, **memory)
                       if prioritized else RunReplay(runs, replay_capacity, **memory))
        self.explorer = EpsilonOU(runs, k, width, low, high, epsilon_initial=epsilon_initial,
                                  epsilon_final=epsilon_final, epsilon_episodes=epsilon_episodes, ou_theta=ou_theta,
                                  ou_sigma=ou_sigma, random_params=random_params)
        self.register_buffer("last_params", torch.zeros(runs, width))
        self.updates = 0
        self.calls = 0  # update() calls since ready (update_every counts them)
        self.stats: dict[str, Tensor] = {}

    # ----------------------------------------------------------------------------------------- acting
    def to_nets(self, x: Tensor) -> Tensor:
        """``[R, ...]`` per run to ``[nets, R / nets, ...]``, the networks' batch layout."""
        return x.reshape(self.nets, -1, *x.shape[1:])

    def from_nets(self, x: Tensor) -> Tensor:
        """``[nets, R / nets, ...]`` back to ``[R, ...]``."""
        return x.reshape(self.runs, *x.shape[2:])

    def scale_obs(self, obs: Tensor) -> Tensor:
        """Observations mapped to [-1, 1] (MP-DQN's ``ScaledStateWrapper``), or as they are."""
        if self.obs_scale is None or self.obs_shift is None:
            return obs
        return obs * self.obs_scale + self.obs_shift

    def q_values(self, net: MultiPassQ, obs: Tensor, params: Tensor) -> Tensor:
        """``[R, B, K]`` Q(s, k, x_k) of the multi-pass (or single-pass) head ``net``."""
        return net(obs, params) if self.multipass else net.full_pass(obs, params)

    def candidate_values(self, net: MultiPassQ, obs: Tensor, params: Tensor) -> Tensor:
        """``[R, B, C, K]`` values of ``net`` for C parameter vectors per state (``params [R, B, C, W]``), no grad."""
        if self.multipass:
            return net.candidates(obs, params)
        n, b, c, w = params.shape
        states = obs.unsqueeze(2).expand(n, b, c, obs.shape[-1]).reshape(n, b * c, -1)
        with torch.no_grad():
            return self.q_values(net, states, params.reshape(n, b * c, w)).reshape(n, b, c, -1)

    def env_params(self, action: Tensor, params: Tensor) -> Tensor:
        """The ``[R, P]`` parameters of the chosen actions from the all-actions vector ``[R, W]``, clipped."""
        chosen = params.gather(1, self.slot_index[action])
        chosen = torch.where(self.slot_used[action], chosen, self.pad_value[action])
        return self.space.to(params.device).clip(action, chosen)

    @torch.no_grad()
    def act(self, obs: Tensor, generator: torch.Generator | None = None, explore: bool = True) -> ParamAction:
        """The action of every run for ``obs [R, S]``: epsilon-greedy + OU noise, or greedy (``explore=False``).

        Greedy: ``argmax_k Q(s, k, x_k(s))`` with the actor's parameters, clipped into the bounds.
        """
        s = self.to_nets(self.scale_obs(obs))
        params = self.actor(s)  # [nets, R / nets, W]
        q = self.from_nets(self.q_values(self.q, s, params))
        params = self.from_nets(params)
        if explore:
            action, params = self.explorer(q, params, self.owner, generator)
        else:
            action = q.argmax(dim=1)
        params = torch.minimum(torch.maximum(params, self.param_low), self.param_high)
        self.last_params.copy_(params)
        return ParamAction(action, self.env_params(action, params))

    # -------------------------------------------------------------------------------------- learning
    @torch.no_grad()
    def observe(self, t: Experience) -> None:
        """Store one transition of every run (``params`` either ``[R, P]`` as acted or ``[R, W]``).

        With ``[R, P]`` parameters, the chosen action's slots of the vector come from them and the
        other actions' from the last :meth:`act`. Episodes that ended advance the epsilon schedule.
        """
        params, width = t.params, self.last_params.shape[1]
        if params.ndim != 2 or params.shape[1] not in (self.space.num_params, width):
            raise ConfigError(f"transition params must be [R, {self.space.num_params}] (as acted) or [R, {width}] "
                              f"(all actions), got {list(params.shape)}")
        if params.shape[1] == self.space.num_params:
            # unused slots write into a spare column: pointing them at a real entry would make its write
            # race the used slot's in scatter_ (action 0 of sizes [1, 2] lost its executed parameter)
            full = torch.cat([self.last_params, self.last_params.new_zeros(params.shape[0], 1)], dim=1)
            index = torch.where(self.slot_used[t.action], self.slot_index[t.action], width)
            params = full.scatter_(1, index, params.to(full.dtype))[:, :width]
        self.replay.add(Experience(self.scale_obs(t.obs), t.action, params, t.reward, self.scale_obs(t.next_obs),
                                   t.terminated, t.truncated))
        self.explorer.end_episodes(t.terminated | t.truncated)

    def ready(self) -> bool:
        """Whether enough transitions are stored to update (``learning_starts``)."""
        return len(self.replay) >= self.learning_starts

    def update(self, generator: torch.Generator | None = None) -> dict[str, Tensor]:
        """``updates_per_step`` minibatch updates of every run (none before ``learning_starts``).

        Returns:
            ``[R]`` diagnostics of the last update (``q_loss``, ``q_grad_norm``, ``actor_grad_norm``), or {}.
        """
        if not self.ready():
            return {}
        self.calls += 1
        if (self.calls - 1) % self.update_every:
            return self.stats
        for _ in range(self.updates_per_step):
            self._update_once(generator)
        return self.stats

    def _update_once(self, generator: torch.Generator | None) -> None:
        if self.shared:  # every stream's share, pooled into one minibatch of the one learner
            b = self.replay.sample(-(-self.batch_size // self.runs), generator)
            b = Batch._make(None if t is None else t.reshape(1, -1, *t.shape[2:]) for t in b)
        else:
            b = self.replay.sample(self.batch_size, generator)
        # ---- the Q-head: regress Q(s, k, x_k) on the (mixed) target
        with torch.no_grad():
            target = bootstrapped_target(b.reward, b.discount, self.next_values(b.next_obs, generator))
            if self.beta > 0:
                target = mixed_target(b.mc_return, target, self.beta, b.mc_valid)
        if self.lr_final_factor is not None:  # no schedule: the optimisers' rates are never touched
            factor = self.current_lr_factor()
            for optimizer, rate in ((self.q_optimizer, self.lr_q), (self.q2_optimizer, self.lr_q),
                                    (self.actor_optimizer, self.lr_actor)):
                for group in () if optimizer is None else optimizer.param_groups:
                    group["lr"] = rate * factor
        per_run, q_sa, q_norm = self._fit_q(self.q, self.q_optimizer, b, target)
        if self.q2 is not None and self.q2_optimizer is not None:
            self._fit_q(self.q2, self.q2_optimizer, b, target)
        if isinstance(self.replay, PrioritizedRunReplay):  # streams' own [R, b] layout in shared mode too
            self.replay.update_priorities(b.slot.reshape(self.runs, -1), (q_sa - target).reshape(self.runs, -1))
        # ---- the actor
        a_params = list(self.actor.parameters())
        with torch.enable_grad():
            x = self.actor(b.obs)  # [R, B, W]
            if self.actor_rule == "pdqn":
                ascent = self.gradient_ascent(b.obs, x.detach())
            else:
                with torch.no_grad():
                    own = self.q_values(self.q, b.obs, x.detach()).gather(-1, b.action.unsqueeze(-1)).squeeze(-1)
                    mask = self.owner[b.action]  # [R, B, W]: the executed action's slots
                    ascent = cacla_direction(b.params * mask, x.detach() * mask, target - own) / b.reward.shape[1]
            if self.actor_search:
                ascent = ascent + self.search_ascent(b.obs, x.detach(), generator)
            grads = torch.autograd.grad(x, a_params, grad_outputs=-ascent)
        a_norm = clip_per_run_(grads, self.clip_grad)
        for p, g in zip(a_params, grads):
            p.grad = g
        self.actor_optimizer.step()
        # ---- target networks
        self.updates += 1
        pairs = [(self.q_target, self.q, self.tau_q), (self.actor_target, self.actor, self.tau_actor)]
        if self.q2_target is not None and self.q2 is not None:
            pairs.append((self.q2_target, self.q2, self.tau_q))
        for target_net, net, tau in pairs:
            if self.target_update == "polyak":
                polyak_update(target_net, net, tau)
            elif self.updates % self.target_period == 0:
                polyak_update(target_net, net, 1.0)
        stats = {"q_loss": per_run.detach(), "q_grad_norm": q_norm, "actor_grad_norm": a_norm}
        self.stats = {key: value.expand(self.runs) for key, value in stats.items()}  # [R] in shared mode too

    def gradient_ascent(self, obs: Tensor, x: Tensor) -> Tensor:
        """``[nets, B, W]`` P-DQN's ascent: the slope of ``mean_b sum_k Q(s, k, x_k)`` at the actor's ``x``,
        through the inverting-gradients bound with ``inverting_gradients``."""
        with torch.enable_grad():
            x_in = x.detach().requires_grad_(True)
            value = self.q_values(self.q, obs, x_in).sum(-1).mean(1)  # [nets]
            (ascent,) = torch.autograd.grad(value.sum(), x_in)
        if self.inverting_gradients:
            ascent = invert_gradients(ascent, x.detach(), self.param_low, self.param_high)
        return ascent

    def search_ascent(self, obs: Tensor, x: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``[nets, B, W]`` the search's share of the actor's ascent: ``search_weight`` times the
        batch mean of :meth:`search_direction` (x * 1.0 == x: weight 1 keeps earlier runs' bits)."""
        return self.search_weight * (self.search_direction(obs, x, generator) / x.shape[1])

    def current_target_noise(self) -> float:
        """The target smoothing's width at this update: ``target_noise``, or its schedule's point."""
        if self.target_noise_final is None:
            return self.target_noise
        done = min(1.0, self.updates / self.target_noise_updates)
        return self.target_noise + (self.target_noise_final - self.target_noise) * done

    def current_lr_factor(self) -> float:
        """The factor on both learning rates at this update: 1, or the point of ``lr_final_factor``'s schedule."""
        if self.lr_final_factor is None:
            return 1.0
        done = min(1.0, max(0.0, (self.updates - self.lr_decay_start) / self.lr_decay_updates))
        return 1.0 + (self.lr_final_factor - 1.0) * done

    @torch.no_grad()
    def next_values(self, next_obs: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``[nets, B]`` ``max_k Q'(s', k, x'(s'))`` of the target networks; ``max_k min(Q1', Q2')`` with
        ``twin_q``; ``x'`` smoothed by ``target_noise`` drawn from ``generator``; clamped into ``value_bounds``."""
        next_x = self.actor_target(next_obs)
        width = self.current_target_noise()
        if width > 0:
            noise = torch.randn(next_x.shape, generator=generator, device=next_x.device, dtype=next_x.dtype)
            noise = (width * noise).clamp(-self.target_noise_clip, self.target_noise_clip)
            next_x = torch.minimum(torch.maximum(next_x + noise, self.param_low), self.param_high)
        # the no-gradient layout of the search, one candidate per state: about half forward's time on a CPU
        one = next_x.unsqueeze(2)
        q = self.candidate_values(self.q_target, next_obs, one)
        if self.q2_target is not None:
            q = torch.minimum(q, self.candidate_values(self.q2_target, next_obs, one))
        value = q.squeeze(2).amax(-1)
        if self.value_bounds is not None:
            value = value.clamp(*self.value_bounds)
        return value

    def _fit_q(self, net: MultiPassQ, optimizer: torch.optim.Optimizer, b: Batch, target: Tensor
               ) -> tuple[Tensor, Tensor, Tensor]:
        """One step of ``net`` toward ``target``; the per-run loss, ``Q(s, a, x)`` before it and the grad norm."""
        q_params = list(net.parameters())
        with torch.enable_grad():
            if self.multipass:  # only pass a of the executed action a
                q_sa = net.chosen(b.obs, b.params, b.action)
            else:
                q_sa = net.full_pass(b.obs, b.params).gather(-1, b.action.unsqueeze(-1)).squeeze(-1)
            if self.loss == "mse":
                losses = (q_sa - target).pow(2)
            else:
                losses = nn.functional.huber_loss(q_sa, target, reduction="none")
            per_run = (losses if b.weight is None else losses * b.weight).mean(1)
            grads = torch.autograd.grad(per_run.sum(), q_params)
        norm = clip_per_run_(grads, self.clip_grad)
        for p, g in zip(q_params, grads):
            p.grad = g
        optimizer.step()
        return per_run.detach(), q_sa.detach(), norm

    @torch.no_grad()
    def search_direction(self, obs: Tensor, x: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """``[nets, B, W]``: for every state and action k, ``max(A, 0) * (c_k - x_k)`` on k's slots.

        ``c_k`` is the best under ``Q(s, k, .)`` of ``actor_search`` draws in k's bounds (uniform, or around
        ``x_k`` with ``search_sigma``, the last ``search_uniform`` of them uniform), and
        ``A = Q(s, k, c_k) - Q(s, k, x_k)``. Multi-pass: each action's value sees only its own slots,
        so one all-actions draw serves every action. Single pass: each action's draws keep the actor's
        parameters in the other actions' slots (K times the evaluations).

        Args:
            obs: ``[nets, B, S]`` observations (scaled as the networks see them).
            x: ``[nets, B, W]`` the actor's parameters at them.
            generator: source of the draws.
        """
        n, b, w = x.shape
        m, k = self.actor_search, self.num_actions
        owner = self.owner.to(x.dtype)  # [K, W]: each slot belongs to one action
        if self.search_sigma is None:
            candidates = self._uniform_draws(x, m, generator)  # [n, B, M, W]
        else:
            noise = torch.randn(n, b, m, w, generator=generator, device=x.device, dtype=x.dtype)
            candidates = torch.minimum(torch.maximum(x.unsqueeze(2) + self.search_sigma * noise, self.param_low),
                                       self.param_high)
            if self.search_uniform:  # drawn after the local ones: U = 0 keeps earlier runs' bits
                u = self.search_uniform
                candidates = torch.cat([candidates[:, :, :m - u], self._uniform_draws(x, u, generator)], dim=2)
        if self.multipass:
            tried = candidates
        else:  # candidate (k, j): the actor's parameters with k's slots from draw j
            mine = x[:, :, None, None, :]
            tried = (mine + owner[:, None, :] * (candidates[:, :, None] - mine)).reshape(n, b, k * m, w)
        tried = torch.cat([x.unsqueeze(2), tried], dim=2)
        q = self.candidate_values(self.q, obs, tried)  # [n, B, 1 + ..., K]
        if self.q2 is not None:  # the smaller of the two heads: draws that fool one head are not followed
            q = torch.minimum(q, self.candidate_values(self.q2, obs, tried))
        own = q[:, :, 0]  # [n, B, K]
        drawn = q[:, :, 1:] if self.multipass else q[:, :, 1:].reshape(n, b, k, m, k).diagonal(dim1=2, dim2=4)
        best_q, best = drawn.max(dim=2)  # [n, B, K]: the best draw of each action
        advantage = (best_q - own).clamp(min=0)
        picked = candidates.gather(2, best.unsqueeze(-1).expand(n, b, k, w))  # [n, B, K, W]
        target = (picked * owner).sum(2)
        return (advantage.unsqueeze(-1) * owner).sum(2) * (target - x)

    def _uniform_draws(self, x: Tensor, count: int, generator: torch.Generator | None) -> Tensor:
        """``[nets, B, count, W]`` parameters uniform in the bounds, for every state of ``x [nets, B, W]``."""
        n, b, w = x.shape
        draws = torch.rand(n, b, count, w, generator=generator, device=x.device, dtype=x.dtype)
        return self.param_low + draws * (self.param_high - self.param_low)

    def get_extra_state(self) -> dict:
        """Saved in ``state_dict``: the update count and both optimisers' states (a checkpoint resumes exactly)."""
        state = {"updates": self.updates, "calls": self.calls, "q_optimizer": self.q_optimizer.state_dict(),
                 "actor_optimizer": self.actor_optimizer.state_dict()}
        if self.q2_optimizer is not None:
            state["q2_optimizer"] = self.q2_optimizer.state_dict()
        return state

    def set_extra_state(self, state: dict) -> None:
        self.updates = int(state["updates"])
        self.calls = int(state.get("calls", self.updates))
        self.q_optimizer.load_state_dict(state["q_optimizer"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        if self.q2_optimizer is not None:
            self.q2_optimizer.load_state_dict(state["q2_optimizer"])

    @torch.no_grad()
    def set_initial_params(self, params: Tensor, weight: Tensor | None = None) -> None:
        """Start the actor at ``s weight + params`` (MP-DQN's hand-crafted ``initialise_params``).

        ``params [W]`` is the fixed passthrough's bias, ``weight [S, W]`` its weight (default 0: the
        same parameters in every state), in the learner's units (scaled observations, parameters as
        acted); the target actor follows. :mod:`torchparam.learners.priors` holds MP-DQN's.
        """
        width = self.last_params.shape[1]
        params = torch.as_tensor(params, dtype=torch.float32).reshape(width)
        pass_weight = self.actor.pass_weight
        w = torch.zeros(pass_weight.shape[1:]) if weight is None else torch.as_tensor(weight, dtype=torch.float32)
        if w.shape != pass_weight.shape[1:]:
            raise ConfigError(f"the initial passthrough weight must be {list(pass_weight.shape[1:])}, "
                              f"got {list(w.shape)}")
        self.actor.set_passthrough(w, params)
        polyak_update(self.actor_target, self.actor, 1.0)


@torch.no_grad()
def evaluate_greedy(learner: PDQNLearner, env, episodes: int, generator: torch.Generator | None = None,
                    max_steps: int = 1_000_000) -> Tensor:
    """Returns of the first ``episodes`` greedy episodes of every run, ``[R, episodes]`` (NaN if unfinished).

    Run r of ``env`` (a separate :class:`~torchparam.envs.base.TensorEnv`, reset here) is played by
    run r of the learner with :meth:`PDQNLearner.act` ``(explore=False)``: argmax Q with x(s), no noise.
    The learner's weights are not changed.
    """
    integer("episodes", episodes, ge=1)
    if env.runs != learner.runs:
        raise ConfigError(f"the learner has {learner.runs} runs but the evaluation environment {env.runs}")
    obs = env.reset(generator)
    runs = env.runs
    returns = torch.full((runs, episodes), math.nan, dtype=torch.float64)
    running = torch.zeros(runs, dtype=torch.float64)
    done = torch.zeros(runs, dtype=torch.long)
    saved = learner.last_params.clone()
    for _ in range(max_steps):
        if bool((done >= episodes).all()):
            break
        res = env.step(learner.act(obs, generator, explore=False), generator)
        running += res.reward.double().cpu()
        ended = (res.terminated | res.truncated).cpu()
        finish = ended & (done < episodes)
        if bool(finish.any()):
            idx = finish.nonzero().squeeze(1)
            returns[idx, done[idx]] = running[idx]
            done[idx] += 1
        running[ended] = 0.0
        obs = res.obs
    learner.last_params.copy_(saved)
    return returns
