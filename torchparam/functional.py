"""Pure tensor maths of the method, with shape checks: TD errors, softmax choice, CACLA steps, meta-learning, draws."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

#: The kinds of random tensors the library draws (see :func:`draw`).
DRAWS = ("exponential", "normal", "uniform", "integers")

#: From this many float32 numbers on, :func:`draw` computes Exp(1) draws vectorised (see
#: :func:`exponential`); below it torch's own serial kernel is faster.
FAST_EXPONENTIAL_MIN = 1024

#: The authors' code clamps beta * value at this level before exponentiating.
LOGIT_CLAMP = 700.0


def _check(name: str, x: Tensor, shape: tuple[int, ...]) -> None:
    if x.shape != shape:
        raise ValueError(f"{name} must have shape {list(shape)}, got {list(x.shape)}")


def td_error(reward: Tensor, value: Tensor, next_value: Tensor, terminated: Tensor, gamma: float | Tensor) -> Tensor:
    """One-step TD error ``r + gamma * V(s') * (1 - terminated) - V(s)``.

    Bootstraps through truncation (a time limit is not a terminal state), never through termination.

    Args:
        reward, value, next_value: ``[R]``.
        terminated: ``[R]`` bool.
        gamma: discount in [0, 1], a float or ``[R]``.

    Returns:
        ``[R]`` TD errors.
    """
    runs = reward.shape
    _check("value", value, runs)
    _check("next_value", next_value, runs)
    _check("terminated", terminated, runs)
    bootstrap = next_value.masked_fill(terminated, 0.0)
    return reward + gamma * bootstrap - value


def q_learning_error(
    reward: Tensor, q: Tensor, next_q: Tensor, action: Tensor, terminated: Tensor, gamma: float | Tensor
) -> Tensor:
    """Q-learning TD error ``r + gamma * max_b Q(s', b) - Q(s, a)`` (paper eq. 1), ``[R]``."""
    if q.ndim != 2:
        raise ValueError(f"q must be [R, K], got {list(q.shape)}")
    _check("next_q", next_q, tuple(q.shape))
    _check("action", action, (q.shape[0],))
    q_sa = q[run_index(q.shape[0], q.device), action]
    return td_error(reward, q_sa, next_q.amax(dim=1), terminated, gamma)


def boltzmann_logits(values: Tensor, beta: Tensor, clamp: float | None = LOGIT_CLAMP) -> Tensor:
    """Logits ``beta * value`` of the Boltzmann softmax (paper eq. 2), clamped like the authors' code.

    Args:
        values: ``[R, K]`` action values (Q-values, possibly plus bonuses).
        beta: ``[R]`` inverse temperatures.
        clamp: upper bound on ``beta * value``; ``None`` disables it.
    """
    if values.ndim != 2:
        raise ValueError(f"values must be [R, K], got {list(values.shape)}")
    _check("beta", beta, (values.shape[0],))
    logits = beta.unsqueeze(1) * values
    return logits.clamp(max=clamp) if clamp is not None else logits


def epsilon_greedy_probs(values: Tensor, epsilon: Tensor) -> Tensor:
    """``[R, K]`` probabilities of epsilon-greedy: ``epsilon / K`` on every action, ``1 - epsilon`` more on the
    argmax of ``values [R, K]`` (``epsilon [R]``), MP-DQN's choice of the discrete action.

    >>> epsilon_greedy_probs(torch.tensor([[0.0, 2.0, 1.0]]), torch.tensor([0.3])).tolist()
    [[0.10000000149011612, 0.800000011920929, 0.10000000149011612]]
    """
    eps = epsilon.to(values.dtype)[:, None]
    greedy = torch.nn.functional.one_hot(values.argmax(dim=1), values.shape[1]).to(values.dtype)
    return eps / values.shape[1] + (1.0 - eps) * greedy


def sample_categorical(logits: Tensor, generator: torch.Generator | None) -> tuple[Tensor, Tensor]:
    """Draw one action per run from ``softmax(logits)``.

    The draw is ``argmax(probs / E)`` with ``E ~ Exp(1)`` per entry (the Gumbel-max trick), which is
    exactly what ``torch.multinomial(probs, 1)`` computes, with the same draws from the generator, but
    without its validity checks, which synchronise with the device three times per call. For many
    runs the softmax runs over the leading axis of ``logits.T`` (several times faster for a few
    actions; the probabilities may differ from the last-axis kernel's in the last bit). The argmax
    then runs over a contiguous copy of the ratios: the same actions, 4 to 5 times faster.

    Returns:
        ``(action [R] long, probs [R, K])``.
    """
    if logits.shape[0] >= 128:
        probs = torch.softmax(logits.t(), dim=0).t()
    else:
        probs = torch.softmax(logits, dim=-1)
    noise = draw("exponential", probs.shape, generator, dtype=probs.dtype, device=probs.device)
    # the ratio takes the transposed layout of probs; argmax over a strided last axis is 4-5x slower
    return probs.detach().div(noise).contiguous().argmax(-1), probs


class Draw(NamedTuple):
    """What one random tensor of a step is: kind, shape, dtype, device (and the bound of integers)."""

    kind: str
    shape: tuple[int, ...]
    dtype: torch.dtype
    device: torch.device
    high: int | None = None


def draw(kind: str, shape: Sequence[int], generator: torch.Generator | Drawn | None, *,
         dtype: torch.dtype = torch.float32, device: torch.device | str | None = None,
         high: int | None = None) -> Tensor:
    """One random tensor: ``"exponential"`` (Exp(1)), ``"normal"`` (N(0, 1)), ``"uniform"`` ([0, 1)) or
    ``"integers"`` (``[0, high)``, int64), drawn from ``generator``.

    Every random number of the step loop comes through here, so that a :class:`Drawn` (numbers drawn
    beforehand, in the same order, from the same generator) can stand in for the generator where
    one cannot be passed (a compiled step).
    """
    if isinstance(generator, Drawn):
        return generator.take(Draw(kind, tuple(shape), dtype, torch.device(device or "cpu"), high))
    if kind == "exponential":
        return exponential(tuple(shape), generator, dtype=dtype, device=device)
    if kind == "normal":
        return torch.randn(tuple(shape), generator=generator, dtype=dtype, device=device)
    if kind == "uniform":
        return torch.rand(tuple(shape), generator=generator, dtype=dtype, device=device)
    if kind == "integers":
        if high is None:
            raise ValueError("draw: kind='integers' needs high, got None")
        return torch.randint(high, tuple(shape), generator=generator, device=device)
    raise ValueError(f"draw: kind must be one of {list(DRAWS)}, got {kind!r}")


def epsilon_explore(epsilon: Tensor, num_actions: int, generator: torch.Generator | Drawn | None
                    ) -> tuple[Tensor, Tensor]:
    """The two draws of an epsilon-greedy choice, per run: ``explore [R]`` (a uniform number below
    ``epsilon [R]``) and the ``random_action [R]`` it would take (uniform over ``num_actions``), in that order.

    The epsilon-greedy explorers share them so that their draws stay in one order; each then picks its own
    exploiting action (``torch.where(explore, random_action, exploit)``).
    """
    runs, dev = epsilon.shape[0], epsilon.device
    explore = draw("uniform", (runs,), generator, device=dev) < epsilon
    return explore, draw("integers", (runs,), generator, device=dev, high=num_actions)


def linear_anneal(done: Tensor, length: int, initial: Tensor, final: Tensor) -> Tensor:
    """``[R]`` a linear schedule from ``initial`` to ``final`` after ``done [R]`` of ``length`` steps or episodes,
    held at ``final`` from ``length`` on (``length`` 0: ``final`` from the start).

    MP-DQN's epsilon schedule, shared by ``explorer=epsilon_ou`` and the meta explorers' ``choice=epsilon``.
    """
    if length == 0:
        return final.clone()
    frac = (done.to(initial.dtype) / length).clamp(max=1.0)
    return initial + (final - initial) * frac


def exponential(shape: tuple[int, ...], generator: torch.Generator | None, *, dtype: torch.dtype = torch.float32,
                device: torch.device | str | None = None) -> Tensor:
    """Exp(1) draws: the numbers of ``torch.empty(shape).exponential_(generator)``, faster for many.

    On the CPU, ``exponential_`` draws one 64-bit word per number and computes ``-log1p(-u)`` with
    ``u`` its low 53 bits over 2**53, in double precision, one number at a time (18 ns each here).
    For many float32 numbers the same words come from ``random_`` on int64 (which keeps those 53
    bits) and the same arithmetic runs vectorised: 2.5 to 3 times faster, the generator left in the
    same state, and the same float32 numbers (all of 10**8 checked; the vectorised double log1p
    may differ from the C library's in the last bit, which rounding to float32 absorbs). float64,
    other devices and small draws keep ``exponential_``.
    """
    on_cpu = (device is None or torch.device(device).type == "cpu") and \
        (generator is None or generator.device.type == "cpu")
    if dtype != torch.float32 or not on_cpu or math.prod(shape) < FAST_EXPONENTIAL_MIN:
        return torch.empty(shape, dtype=dtype, device=device).exponential_(generator=generator)
    words = torch.empty(shape, dtype=torch.int64).random_(generator=generator)
    u = words.bitwise_and_((1 << 53) - 1).to(torch.float64).mul_(2.0 ** -53)
    return u.neg_().log1p_().neg_().to(torch.float32)


class Drawn:
    """Random tensors drawn beforehand, handed out in order: a stand-in for the generator of a step.

    ``Drawn(None)`` hands out placeholders and keeps the list of what was asked (:attr:`asked`): a dry
    run of a step finds the draws it makes. ``Drawn(tensors)`` hands out the tensors, which
    :meth:`ahead` drew from the real generator in the order the eager steps would have drawn them.

    >>> plan = Drawn(None); _ = draw("normal", (2, 1), plan); plan.asked[0].kind
    'normal'
    """

    def __init__(self, tensors: Sequence[Tensor] | None):
        self.tensors = tensors
        self.asked: list[Draw] = []

    def take(self, want: Draw) -> Tensor:
        i = len(self.asked)
        self.asked.append(want)
        if self.tensors is None:  # a dry run: any valid numbers do
            return torch.ones(want.shape, dtype=torch.int64 if want.kind == "integers" else want.dtype,
                              device=want.device) * (0 if want.kind == "integers" else 0.5)
        return self.tensors[i]

    @staticmethod
    def ahead(plan: Sequence[Draw], steps: int, generator: torch.Generator) -> list[list[Tensor]]:
        """The tensors of ``steps`` steps that draw ``plan`` each, from ``generator``, in step order."""
        return [[draw(d.kind, d.shape, generator, dtype=d.dtype, device=d.device, high=d.high) for d in plan]
                for _ in range(steps)]


def run_index(runs: int, device: torch.device) -> Tensor:
    """``arange(runs)`` on ``device``, cached: the row index of ``x[rows, action]`` (never write to it)."""
    key = (runs, torch.device(device))
    rows = _RUN_INDEX.get(key)
    if rows is None:
        rows = _RUN_INDEX[key] = torch.arange(runs, device=device)
    return rows


_RUN_INDEX: dict[tuple[int, torch.device], Tensor] = {}


def actor_step(
    delta: Tensor, executed: Tensor, theta: Tensor, lr: float | Tensor, rule: str = "delta"
) -> Tensor:
    """The actor's step on its output for the executed action (paper eq. 4).

    ``rule="delta"`` (the paper, after Caluwaerts et al. 2012): ``lr * delta * (x - theta)`` on every step.
    ``rule="cacla"`` (van Hasselt & Wiering 2007): ``lr * (x - theta)`` only where ``delta > 0``.

    Args:
        delta: ``[R]`` critic TD errors.
        executed: ``[R, P]`` executed parameters x.
        theta: ``[R, P]`` the actor's parameters of the executed action.
        lr: actor learning rate alpha_A, a float or ``[R]``.
        rule: ``"delta"`` or ``"cacla"``.

    Returns:
        ``[R, P]`` coefficients for the gradient step on ``theta``.
    """
    _check("executed", executed, tuple(theta.shape))
    _check("delta", delta, (theta.shape[0],))
    diff = executed - theta
    if isinstance(lr, Tensor):
        lr = lr.unsqueeze(-1)
    if rule == "delta":
        return lr * delta.unsqueeze(1) * diff
    if rule == "cacla":
        return lr * (delta > 0).unsqueeze(1).to(diff.dtype) * diff
    raise ValueError(f"actor rule must be 'delta' or 'cacla', got {rule!r}")


def one_hot_coefficient(index: Tensor, value: Tensor, size: int) -> Tensor:
    """``[R, size]`` zeros with ``value[r]`` at ``index[r]``: a step on one output of a network."""
    out = torch.zeros(index.shape[0], size, dtype=value.dtype, device=value.device)
    out[run_index(index.shape[0], index.device), index] = value
    return out


def meta_update(reward: Tensor, r_short: Tensor, r_long: Tensor, m: Tensor, tau1: Tensor, tau2: Tensor, mu: Tensor,
                *, filter_r: Tensor | bool = False, integrated: Tensor | bool = True,
                gain: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """One step of the meta-learner of Khamassi & Tzafestas (2016), eq. 5-6: the averages and m after a reward.

    ::

        r_short' = r_short + (r - r_short) / tau1
        r_long'  = r_long + (u - r_long) / tau2          u = r_short' (paper), or r where filter_r
        m'       = m + mu (r_short' - r_long') gain      where integrated (gain 1 unless given)
                 = mu (r_short' - r_long')               elsewhere (the paper's direct reading)

    Args:
        reward, r_short, r_long, m: ``[R]`` (or any one shape shared by all inputs).
        tau1, tau2, mu: time constants and meta learning rate, the same shape.
        filter_r: where the long average filters r instead of r_short: a bool tensor of that shape, or
            a bool for every run (which saves the selection).
        integrated: where m integrates (else it is set): a bool tensor or a bool for every run.
        gain: multiplies the integrated step (the Schweighofer-Doya perturbation), or None.

    Returns:
        New tensors ``(r_short', r_long', m')``; the inputs are not written.

    >>> one = torch.ones(1)
    >>> meta_update(one, 0 * one, 0 * one, 0 * one, 2 * one, 4 * one, one)
    (tensor([0.5000]), tensor([0.1250]), tensor([0.3750]))
    """
    shape = tuple(reward.shape)
    for name, x in (("r_short", r_short), ("r_long", r_long), ("m", m), ("tau1", tau1), ("tau2", tau2), ("mu", mu)):
        _check(name, x, shape)
    for name, flag in (("filter_r", filter_r), ("integrated", integrated), ("gain", gain)):
        if isinstance(flag, Tensor):
            _check(name, flag, shape)
    r_short = r_short + (reward - r_short) / tau1
    if isinstance(filter_r, Tensor):
        filtered = torch.where(filter_r, reward, r_short)
    else:
        filtered = reward if filter_r else r_short
    r_long = r_long + (filtered - r_long) / tau2
    change = mu * (r_short - r_long)
    learned = change if gain is None else change * gain
    if isinstance(integrated, Tensor):
        m = torch.where(integrated, m + learned, change)
    else:
        m = m + learned if integrated else change
    return r_short, r_long, m


def affine_beta(m: Tensor, slope: Tensor, b0: Tensor) -> Tensor:
    """F of the meta-learner: ``beta = max(0, slope * m + b0)``, ``[R]``.

    Args:
        m: ``[R]`` meta-parameters.
        slope, b0: ``[R]`` slope (>= 0) and offset (beta at m = 0).
    """
    _check("slope", slope, tuple(m.shape))
    _check("b0", b0, tuple(m.shape))
    return (slope * m + b0).clamp(min=0.0)


def sigmoid_width(x: Tensor, sigma_max: Tensor, sigma_zero: Tensor, shift: Tensor | None = None) -> Tensor:
    """G of the meta-learner: ``sigma_max / (1 + (sigma_max / sigma_zero - 1) * exp(x))``, without overflow.

    It falls from ``sigma_max`` (x -> -inf) through ``sigma_zero`` (x = 0) to 0 (x -> +inf).

    Args:
        x: ``[R]`` or ``[R, K]`` argument (the meta-parameter times the gain).
        sigma_max: ``[R]`` ceiling.
        sigma_zero: ``[R]`` value at 0, in ``(0, sigma_max]``.
        shift: ``width_shift(sigma_max, sigma_zero)`` if already computed.

    >>> two = torch.full((1,), 2.0)
    >>> sigmoid_width(torch.zeros(1), 10 * two, two)
    tensor([2.])
    """
    runs = (x.shape[0],) if x.ndim else ()
    _check("sigma_max", sigma_max, runs)
    _check("sigma_zero", sigma_zero, runs)
    if shift is None:
        shift = width_shift(sigma_max, sigma_zero)
    if x.ndim == 2:
        sigma_max, shift = sigma_max[:, None], shift[:, None]
    return sigma_max * torch.sigmoid(-(x + shift))


def width_shift(sigma_max: Tensor, sigma_zero: Tensor) -> Tensor:
    """``log(sigma_max / sigma_zero - 1)``, the shift of :func:`sigmoid_width` (-inf when G is constant)."""
    return torch.log(sigma_max / sigma_zero - 1.0)
