"""The ExplorationModule interface: how to choose now, and what to learn from what happened."""

from __future__ import annotations

from typing import Any, ClassVar, NamedTuple

import torch
from torch import Tensor, nn

from torchparam.checks import Number, check_buffer, hparams_of, optional
from torchparam.errors import ConfigError
from torchparam.functional import run_index, sample_categorical
from torchparam.spaces import ParamAction, ParamActionSpace

#: The authors' code never lets a Gaussian width fall below this.
SIGMA_FLOOR = 0.1


class Exploration(NamedTuple):
    """How to explore right now.

    Attributes:
        logits: ``[R, K]`` softmax logits over the discrete actions.
        sigma: ``[R, K, P]`` Gaussian widths of every action's parameters.
        beta: ``[R]`` the inverse temperature in force (for logs).

    >>> exp = Exploration(torch.zeros(2, 3), torch.ones(2, 3, 1), torch.ones(2))
    >>> exp.logits.softmax(-1)[0]
    tensor([0.3333, 0.3333, 0.3333])
    """

    logits: Tensor
    sigma: Tensor
    beta: Tensor


class Decision(NamedTuple):
    """A sampled action together with the distribution it came from (what :meth:`ExplorationModule.act` returns).

    >>> from torchparam.explore import FixedExplorer
    >>> from torchparam.spaces import ParamActionSpace
    >>> d = FixedExplorer(2, 3, 1, beta=0.0, sigma=5.0).act(torch.ones(2, 1), torch.zeros(2, 3), torch.zeros(2, 3, 1),
    ...                                                     ParamActionSpace.uniform(3, 1, -10, 10), None)
    >>> d.action.param.shape, d.sigma.tolist()
    (torch.Size([2, 1]), [[5.0], [5.0]])
    """

    action: ParamAction
    probs: Tensor  # [R, K] probabilities of the discrete choice
    sigma: Tensor  # [R, P] width used for the executed action's parameters
    beta: Tensor  # [R]
    center: Tensor | None = None  # [R, P] the actor's theta of the executed action (the centre of the draw)


class Transition(NamedTuple):
    """What an explorer may learn from: one lockstep step of R runs (the argument of ``observe``).

    >>> from torchparam.spaces import ParamAction
    >>> no = torch.zeros(2, dtype=torch.bool)
    >>> t = Transition(torch.ones(2, 1), ParamAction(torch.tensor([0, 1]), torch.zeros(2, 1)), torch.ones(2),
    ...                torch.ones(2, 1), no, no)
    >>> t.reward.shape
    torch.Size([2])
    """

    obs: Tensor
    action: ParamAction
    reward: Tensor
    next_obs: Tensor
    terminated: Tensor
    truncated: Tensor


def fill_missing_buffers(module: nn.Module, state_dict: dict, prefix: str, zero: tuple[str, ...] = (),
                         kept: tuple[str, ...] = ()) -> None:
    """Add to ``state_dict`` the buffers a checkpoint from an older version lacks, so the strict load still checks
    the rest: ``zero`` at zero (a counter or a sum that starts anew), ``kept`` at the module's own values (the
    config's). For a subclass's ``_load_from_state_dict``."""
    for name in zero:
        state_dict.setdefault(prefix + name, torch.zeros_like(getattr(module, name)))
    for name in kept:
        state_dict.setdefault(prefix + name, getattr(module, name).clone())


class ExplorationModule(nn.Module):
    """Base class of exploration controllers; their state lives in buffers.

    Subclasses implement :meth:`forward` (logits and widths now) and, when they learn,
    :meth:`observe`. :meth:`act` samples the discrete action from the softmax and its parameters
    from a Gaussian around the actor's ``theta``; override it for other distributions.
    :meth:`stats` returns per-run tensors to log, keyed by TensorBoard tag.

    A subclass declares its per-run hyper-parameters once, in :attr:`HPARAMS`, registers them in
    its constructor with :func:`torchparam.checks.register_hparams` (prefix ``"explorer"``) and
    ends it with :meth:`check_hparams`; a run-axis sweep may then set exactly those buffers.

    >>> class Greedy(ExplorationModule):
    ...     def forward(self, obs, q):
    ...         beta = torch.full((q.shape[0],), 1e3)
    ...         return Exploration(beta[:, None] * q, torch.ones(*q.shape, 1), beta)
    >>> Greedy()(torch.ones(2, 1), torch.tensor([[0.0, 1.0], [2.0, 0.0]])).logits.argmax(-1)
    tensor([1, 0])
    """

    #: Per-run hyper-parameters: the name of an ``[R]`` float buffer -> the check every value of it meets.
    #: State buffers (running averages, counters) are not hyper-parameters and are not declared.
    HPARAMS: ClassVar[dict[str, Number]] = {}

    def check_hparams(self) -> None:
        """Check every declared hyper-parameter buffer run by run, then the relations between them.

        The constructor calls it, and a run-axis sweep calls it again after writing its values into
        the buffers. Subclasses with relations (``sigma_zero <= sigma_max``) extend it.

        Raises:
            ConfigError: naming the key (``explorer.NAME``), what was expected and the first bad run.
        """
        for name, check in hparams_of(self).items():
            check_buffer(f"explorer.{name}", getattr(self, name), check)

    def check_q(self, q: Tensor) -> None:
        """Refuse action values ``q`` that are not ``[R, num_actions]`` (a shape check: no host synchronisation).

        Raises:
            ConfigError: naming the number of actions the explorer was built for and the number in ``q``.
        """
        k = getattr(self, "num_actions", None)
        if q.ndim != 2 or (k is not None and q.shape[1] != k):
            raise ConfigError(f"explorer={type(self).__name__} was built for num_actions={k}, but q has shape "
                              f"{list(q.shape)}" + (f" ({q.shape[1]} actions)" if q.ndim == 2 else "")
                              + "; build it with the task's number of actions")

    def forward(self, obs: Tensor, q: Tensor) -> Exploration:  # pragma: no cover - interface
        raise NotImplementedError

    def observe(self, transition: Transition) -> None:
        """Learn from the transition that just happened (default: nothing to learn)."""

    def episode_settings(self) -> list[tuple[str, str]]:
        """The settings whose effect waits on episodes ending, each as (``explorer.KEY=VALUE``, what would
        happen and what to set instead): on a task that never ends one (``TensorEnv.episodic`` false) they
        would stay where they start, so the app refuses them (default: none)."""
        return []

    def stats(self) -> dict[str, Tensor]:
        """Per-run ``[R]`` (or ``[R, K]``) tensors describing the explorer's state, for logs.

        The loop records them a few steps later than it asks for them, so return tensors that later
        steps do not write to in place (a clone of a buffer that :meth:`observe` updates in place).
        """
        return {}

    def act(self, obs: Tensor, q: Tensor, theta: Tensor, space: ParamActionSpace,
            generator: torch.Generator | None) -> Decision:
        """Sample one parameterized action per run.

        Args:
            obs: ``[R, S]`` observations.
            q: ``[R, K]`` action values from the agent's Q-head.
            theta: ``[R, K, P]`` the actor's current parameters.
            space: the action space (bounds, grid).
            generator: the source of randomness.
        """
        exp = self(obs, q)
        action, probs = sample_categorical(exp.logits, generator)
        rows = run_index(action.shape[0], action.device)
        # one width for every action (an expanded [R, 1, P]) needs no indexing
        sigma = exp.sigma[:, 0] if exp.sigma.stride(1) == 0 else exp.sigma[rows, action]
        sigma = sigma.clamp(min=SIGMA_FLOOR)
        center = theta[rows, action]
        param = space.gaussian(action, center, sigma, generator)
        return Decision(ParamAction(action, param), probs, sigma, exp.beta, center)


def derived(module: nn.Module, key: str, compute, *tensors: Tensor):
    """``compute(*tensors)``, kept on ``module`` until one of ``tensors`` is replaced or written in place.

    For values the step uses every time but that only change with hyper-parameter buffers (a sweep
    writes them, ``load_state_dict`` copies into them, ``.to()`` replaces them): for example whether
    any run has noise on, or a constant shift. Saves the ops, and the host synchronisation of a
    Python bool, on every step.
    """
    memo = module.__dict__.setdefault("_derived", {})
    hit = memo.get(key)
    if hit is not None and torch.compiler.is_compiling():  # buffers do not change within a compiled run
        return hit[1]
    stamp = [(t, t._version) for t in tensors]
    if hit is not None and all(a is t and v == t._version for (a, v), t in zip(hit[0], tensors)):
        return hit[1]
    value = compute(*tensors)
    memo[key] = (stamp, value)
    return value


def copy_derived(source: nn.Module, target: nn.Module) -> None:
    """Copy the :func:`derived` values of every submodule of ``source`` onto the matching one of ``target``.

    ``target`` and ``source`` must have the same module tree (``source`` a deep copy of ``target``,
    for example, that ran a dry step): a compiled step then reuses what the dry run derived from
    the buffers instead of deriving it again while tracing.
    """
    for real, dry in zip(target.modules(), source.modules(), strict=True):
        real.__dict__.setdefault("_derived", {}).update(dry.__dict__.get("_derived", {}))


def episodic_schedule(episodes: int, initial: Tensor, final: Tensor,
                      steps_key: str | None = None) -> list[tuple[str, str]]:
    """An epsilon schedule over ``episodes`` that moves (some run's ends differ), as an episode setting."""
    if episodes == 0 or bool((initial == final).all()):
        return []
    instead = f"{steps_key}=N for a schedule in steps, or " if steps_key else ""
    return [(f"explorer.epsilon_episodes={episodes}", f"epsilon would stay at explorer.epsilon_initial; set "
             f"{instead}explorer.epsilon_episodes=0 for explorer.epsilon_final throughout")]


#: The check of the logit clamp of every explorer: null, or a number > 0 (inf: no clamp either).
CLAMP = Number(gt=0, finite=False)


def check_clamp(clamp: Any) -> float | None:
    """``explorer.clamp`` checked: ``None`` or a number > 0 (with -inf every probability would be NaN)."""
    return optional(CLAMP, "explorer.clamp", clamp)
