"""Experience replay per run: ``[R, capacity, ...]`` ring buffers, n-step and Monte-Carlo returns."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from torchparam.checks import integer, number
from torchparam.errors import ConfigError
from torchparam.learners.targets import NStep, discounted_returns, n_step_return


class Experience(NamedTuple):
    """One lockstep transition of R runs, as the learners store it (the explorers' view of a step is
    :class:`torchparam.explore.base.Transition`, with the action as a ``ParamAction``).

    Attributes:
        obs: ``[R, S]`` the state acted in.
        action: ``[R]`` long, the discrete action.
        params: ``[R, W]`` the parameters of *all* actions as acted with (W = sum of the parameter sizes).
        reward: ``[R]``.
        next_obs: ``[R, S]`` the state reached (the true final state where the episode ended).
        terminated: ``[R]`` bool (no bootstrap).
        truncated: ``[R]`` bool (a time limit: bootstrap from ``next_obs``).
    """

    obs: Tensor
    action: Tensor
    params: Tensor
    reward: Tensor
    next_obs: Tensor
    terminated: Tensor
    truncated: Tensor


class Batch(NamedTuple):
    """A minibatch of B transitions per run, every tensor ``[R, B, ...]``.

    Attributes:
        obs, action, params: as in :class:`Experience`.
        reward: ``[R, B]`` discounted sum of the rewards of the n-step window.
        discount: ``[R, B]`` ``gamma^m``, 0 where the window ended in a termination.
        next_obs: ``[R, B, S]`` the bootstrap state (``next_obs`` of the window's last transition).
        mc_return: ``[R, B]`` the Monte-Carlo return from the transition to the end of its episode.
        mc_valid: ``[R, B]`` bool, the episode has ended (the Monte-Carlo return is known).
        slot: ``[R, B]`` the ring slots drawn.
        weight: ``[R, B]`` importance-sampling weights of a prioritized draw (None: uniform).
    """

    obs: Tensor
    action: Tensor
    params: Tensor
    reward: Tensor
    discount: Tensor
    next_obs: Tensor
    mc_return: Tensor
    mc_valid: Tensor
    slot: Tensor
    weight: Tensor | None = None


class RunReplay(nn.Module):
    """A ring buffer of transitions per run, ``[R, capacity, ...]``, filled in lockstep.

    Every call of :meth:`add` writes one transition of every run at the same slot, so all runs hold
    the same number of transitions and a minibatch is ``[R, B]`` slots drawn uniformly and
    independently per run from a ``torch.Generator`` (MP-DQN's ``Memory``, ``agents/memory/memory.py``,
    per run). When full, the oldest transition is overwritten.

    Targets: :meth:`sample` returns the ``n_step`` return of each drawn transition, computed from the
    stored rewards at sampling time (:func:`~torchparam.learners.targets.n_step_return`; windows stop
    at episode ends and at the newest transition), and its Monte-Carlo return, which is written when
    its episode ends (:func:`~torchparam.learners.targets.discounted_returns` over the episode's
    slots). MP-DQN appends a whole episode only once it has ended; here transitions are usable at
    once, and ``mc_valid`` says whether their episode has ended. An episode longer than the capacity
    gets Monte-Carlo returns only for its slots still held.

    The state lives in buffers, so ``state_dict`` holds the whole memory.

    Args:
        runs: R.
        capacity: transitions kept per run (MP-DQN's Platform: 10,000).
        obs_dim: S.
        param_width: W, the width of the all-actions parameter vector.
        gamma: discount of the n-step and Monte-Carlo returns.
        n_step: n >= 1 (1: the one-step target).

    >>> buf = RunReplay(2, 100, obs_dim=3, param_width=2, gamma=0.9)
    >>> len(buf)
    0
    """

    obs: Tensor
    action: Tensor
    params: Tensor
    reward: Tensor
    next_obs: Tensor
    terminated: Tensor
    ended: Tensor
    mc_return: Tensor
    mc_valid: Tensor
    count: Tensor
    episode_start: Tensor

    def __init__(self, runs: int, capacity: int, *, obs_dim: int, param_width: int, gamma: float, n_step: int = 1):
        super().__init__()
        self.runs = integer("runs", runs, ge=1)
        self.capacity = integer("replay.capacity", capacity, ge=1)
        self.gamma = number("gamma", gamma, ge=0, le=1)
        self.n_step = integer("n_step", n_step, ge=1)
        integer("obs_dim", obs_dim, ge=1)
        integer("param_width", param_width, ge=1)
        r, c = runs, capacity
        self.register_buffer("obs", torch.zeros(r, c, obs_dim))
        self.register_buffer("action", torch.zeros(r, c, dtype=torch.long))
        self.register_buffer("params", torch.zeros(r, c, param_width))
        self.register_buffer("reward", torch.zeros(r, c))
        self.register_buffer("next_obs", torch.zeros(r, c, obs_dim))
        self.register_buffer("terminated", torch.zeros(r, c, dtype=torch.bool))
        self.register_buffer("ended", torch.zeros(r, c, dtype=torch.bool))
        self.register_buffer("mc_return", torch.zeros(r, c))
        self.register_buffer("mc_valid", torch.zeros(r, c, dtype=torch.bool))
        #: transitions written so far (the same for every run), and where each run's current episode began
        self.register_buffer("count", torch.zeros((), dtype=torch.long))
        self.register_buffer("episode_start", torch.zeros(r, dtype=torch.long))
        self._count = 0  # a Python mirror of ``count``, to index without synchronising

    def __len__(self) -> int:
        return min(self._count, self.capacity)

    def _load_from_state_dict(self, *args, **kwargs):  # keep the Python mirror in step after a load
        super()._load_from_state_dict(*args, **kwargs)
        self._count = int(self.count)

    @torch.no_grad()
    def add(self, t: Experience) -> None:
        """Write one transition of every run; where an episode ended, fill its Monte-Carlo returns."""
        r = self.runs
        if t.obs.shape != (r, self.obs.shape[2]) or t.params.shape != (r, self.params.shape[2]):
            raise ConfigError(f"transition obs and params must be [{r}, {self.obs.shape[2]}] and "
                              f"[{r}, {self.params.shape[2]}], got {list(t.obs.shape)} and {list(t.params.shape)}")
        slot = self._count % self.capacity
        ended = t.terminated | t.truncated
        self.obs[:, slot] = t.obs
        self.action[:, slot] = t.action
        self.params[:, slot] = t.params
        self.reward[:, slot] = t.reward
        self.next_obs[:, slot] = t.next_obs
        self.terminated[:, slot] = t.terminated
        self.ended[:, slot] = ended
        self.mc_valid[:, slot] = False
        self._count += 1
        self.count.fill_(self._count)
        if bool(ended.any()):
            self._close_episodes(ended)

    def _close_episodes(self, ended: Tensor) -> None:
        """Monte-Carlo returns of the episodes that just ended (runs ``ended``), written into their slots."""
        runs = ended.nonzero().squeeze(1)
        newest = self._count - 1
        start = torch.clamp(self.episode_start[runs], min=max(self._count - self.capacity, 0))
        length = newest - start + 1  # [N]
        span = int(length.max())
        offset = torch.arange(span, device=length.device)
        mask = offset.unsqueeze(0) < length.unsqueeze(1)  # [N, L], step 0 = the episode's first held transition
        absolute = (start.unsqueeze(1) + offset.unsqueeze(0)).clamp(max=newest)
        slots = absolute % self.capacity
        rows = runs.unsqueeze(1).expand_as(slots)
        returns = discounted_returns(self.reward[rows, slots], mask, self.gamma)
        # write only the masked entries (the clamped ones point at the newest slot and hold garbage)
        self.mc_return[rows[mask], slots[mask]] = returns[mask]
        self.mc_valid[rows[mask], slots[mask]] = True
        self.episode_start[runs] = self._count

    @torch.no_grad()
    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> Batch:
        """``batch_size`` transitions per run, drawn uniformly with replacement, with their n-step windows."""
        size = len(self)
        if size == 0:
            raise ConfigError("replay: cannot sample from an empty buffer")
        dev = self.obs.device
        # logical position p (0 = oldest held); absolute index = count - size + p
        pos = torch.randint(0, size, (self.runs, batch_size), generator=generator, device=dev)
        return self._batch(pos + (self._count - size))

    def _batch(self, absolute: Tensor) -> Batch:
        """The transitions at absolute indices ``[R, B]`` (all held), with their n-step windows."""
        dev = self.obs.device
        index = absolute % self.capacity
        rows = torch.arange(self.runs, device=dev).unsqueeze(1)
        if self.n_step == 1:
            nstep = NStep(self.reward[rows, index], (~self.terminated[rows, index]).float() * self.gamma,
                          torch.zeros_like(index))
        else:
            window = absolute.unsqueeze(-1) + torch.arange(self.n_step, device=dev)  # [R, B, n]
            valid = window < self._count
            slots = window.clamp(max=self._count - 1) % self.capacity
            wrows = rows.unsqueeze(-1)
            nstep = n_step_return(self.reward[wrows, slots], self.terminated[wrows, slots], self.ended[wrows, slots],
                                  valid, self.gamma)
        last = (absolute + nstep.last) % self.capacity
        return Batch(self.obs[rows, index], self.action[rows, index], self.params[rows, index], nstep.reward,
                     nstep.discount, self.next_obs[rows, last], self.mc_return[rows, index],
                     self.mc_valid[rows, index], index)


class PrioritizedRunReplay(RunReplay):
    """Proportional prioritized replay (Schaul, Quan, Antonoglou & Silver 2016, "Prioritized Experience
    Replay", ICLR) per run: transition i of a run is drawn with probability ``p_i^alpha / sum_j p_j^alpha``.

    A new transition gets the run's largest priority so far (so it is seen at least once soon);
    :meth:`update_priorities` sets ``p_i = |delta_i| + eps`` after an update. Minibatches carry the
    importance-sampling weights ``(N P(i))^-beta``, divided by their largest in the run's minibatch,
    which the learner multiplies into the TD loss. ``beta`` stays fixed (the paper anneals it to 1;
    for short online runs a constant is the common choice). The sum is taken afresh at every draw
    (``torch.multinomial`` over ``[R, capacity]``), not with a sum tree: at MP-DQN's capacities
    (10,000 to 20,000) this costs less than one network pass.

    Args:
        alpha: how strongly priorities skew the draw (0: uniform).
        beta: exponent of the importance-sampling correction (0: none, 1: full).
        eps: the floor added to every ``|delta|``.
        **kwargs: of :class:`RunReplay`.
    """

    priority: Tensor
    max_priority: Tensor

    def __init__(self, runs: int, capacity: int, *, alpha: float = 0.6, beta: float = 0.4, eps: float = 1e-3,
                 **kwargs):
        super().__init__(runs, capacity, **kwargs)
        self.alpha = number("priority_alpha", alpha, ge=0)
        self.beta = number("priority_beta", beta, ge=0, le=1)
        self.eps = number("priority_eps", eps, gt=0)
        self.register_buffer("priority", torch.zeros(runs, capacity))
        self.register_buffer("max_priority", torch.ones(runs))

    @torch.no_grad()
    def add(self, t: Experience) -> None:
        slot = self._count % self.capacity
        super().add(t)
        self.priority[:, slot] = self.max_priority

    @torch.no_grad()
    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> Batch:
        """``batch_size`` transitions per run, drawn in proportion to their priorities, with their weights."""
        size = len(self)
        if size == 0:
            raise ConfigError("replay: cannot sample from an empty buffer")
        mass = self.priority[:, :size].pow(self.alpha)  # slots 0 .. size-1 are exactly the ones held
        total = mass.sum(1, keepdim=True)
        slot = torch.multinomial(mass, batch_size, replacement=True, generator=generator)  # [R, B]
        oldest = self._count - size
        absolute = oldest + (slot - oldest) % self.capacity
        weight = (size * mass.gather(1, slot) / total).pow(-self.beta)
        return self._batch(absolute)._replace(weight=weight / weight.amax(1, keepdim=True))

    @torch.no_grad()
    def update_priorities(self, slot: Tensor, td_error: Tensor) -> None:
        """``p = |td_error| + eps`` at the drawn ``slot`` ``[R, B]`` (a slot drawn twice keeps one of its values)."""
        new = td_error.abs().to(self.priority.dtype) + self.eps
        self.priority.scatter_(1, slot, new)
        self.max_priority = torch.maximum(self.max_priority, new.amax(1))
