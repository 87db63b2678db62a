"""The one validation layer: small checks that name the key, say what was expected and what came.

Every constructor of the core (agent, nets, envs, explorers, filters) and the app's config
checks use these, so one rule has one wording everywhere. Per-run hyper-parameters are declared
once per class in ``HPARAMS`` (name -> :class:`Number`); :func:`register_hparams` checks and
registers them as ``[R]`` buffers, and the run-axis sweep (``+sweep.GROUP.KEY=[...]``) goes
through the same declarations, so only declared hyper-parameters can be swept and every swept
value meets the same check.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from torchparam.errors import ConfigError


def _fmt(x: float) -> str:
    """A bound as the messages print it: integral bounds exactly, as integers; others in ``g`` format.

    >>> _fmt(2**64), _fmt(1.0), _fmt(0.5), _fmt(1e-8)
    ('18446744073709551616', '1', '0.5', '1e-08')
    """
    if isinstance(x, int) or (math.isfinite(x) and x.is_integer()):
        return str(int(x))
    return f"{x:g}"


@dataclass(frozen=True)
class Number:
    """A real number (finite unless ``finite=False``), optionally an integer, within bounds.

    >>> Number(ge=0)("explorer.beta", 4)
    4.0
    >>> Number(gt=0, le=1).expected
    'a finite number in (0, 1]'
    >>> Number(integer=True, ge=1).expected, Number(integer=True, ge=0).expected
    ('a positive integer', 'an integer >= 0')
    >>> Number(ge=0)("explorer.beta", -1)
    Traceback (most recent call last):
    ...
    torchparam.errors.ConfigError: explorer.beta must be a finite number >= 0, got -1
    """

    ge: float | None = None  # bounds: x >= ge, x > gt, x <= le, x < lt
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    integer: bool = False
    finite: bool = True  # False: +-inf allowed (NaN never is)

    @property
    def expected(self) -> str:
        if self.integer and self.ge == 1 and self.gt is None and self.le is None and self.lt is None:
            return "a positive integer"
        kind = "an integer" if self.integer else "a finite number" if self.finite else "a number"  # never NaN
        low = (self.ge, "[") if self.ge is not None else (self.gt, "(") if self.gt is not None else None
        high = (self.le, "]") if self.le is not None else (self.lt, ")") if self.lt is not None else None
        if low and high:
            return f"{kind} in {low[1]}{_fmt(low[0])}, {_fmt(high[0])}{high[1]}"
        if low:
            return f"{kind} {'>=' if low[1] == '[' else '>'} {_fmt(low[0])}"
        if high:
            return f"{kind} {'<=' if high[1] == ']' else '<'} {_fmt(high[0])}"
        return kind

    def ok(self, x: float | int) -> bool:
        return not ((self.ge is not None and not x >= self.ge) or (self.gt is not None and not x > self.gt)
                    or (self.le is not None and not x <= self.le) or (self.lt is not None and not x < self.lt))

    def __call__(self, key: str, value: Any) -> Any:
        """The checked value (an ``int`` for integers, else a ``float``); :class:`ConfigError` otherwise."""
        bad = isinstance(value, bool) or not isinstance(value, numbers.Real)
        if not bad and self.integer:
            bad = not float(value).is_integer() if math.isfinite(float(value)) else True
        if not bad:
            x = float(value)
            exact = int(value) if isinstance(value, numbers.Integral) else x  # ints compare exactly (2**64 - 1)
            bad = math.isnan(x) or (self.finite and math.isinf(x)) or not self.ok(exact)
        if bad:
            raise ConfigError(f"{key} must be {self.expected}, got {value!r}")
        return int(value) if self.integer else float(value)


@dataclass(frozen=True)
class Choice:
    """One of a few strings.

    >>> Choice(("delta", "cacla"))("agent.actor_rule", "sgd")
    Traceback (most recent call last):
    ...
    torchparam.errors.ConfigError: agent.actor_rule must be one of ['delta', 'cacla'], got 'sgd'
    """

    options: tuple[str, ...]

    @property
    def expected(self) -> str:
        return f"one of {list(self.options)}"

    def __call__(self, key: str, value: Any) -> str:
        if not isinstance(value, str) or value not in self.options:
            raise ConfigError(f"{key} must be {self.expected}, got {value!r}")
        return value


def number(key: str, value: Any, **bounds: Any) -> float:
    """``Number(**bounds)(key, value)``: a finite float within bounds (``ge``, ``gt``, ``le``, ``lt``)."""
    return Number(**bounds)(key, value)


def integer(key: str, value: Any, **bounds: Any) -> int:
    """``Number(integer=True, **bounds)(key, value)``: an int within bounds."""
    return Number(integer=True, **bounds)(key, value)


def interval(key: str, value: Any) -> tuple[float, float]:
    """``(low, high)`` from a list of two finite numbers with low < high (a Hydra list included)."""
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2:
        raise ConfigError(f"{key} must be a list [low, high] of two numbers, got {value!r}")
    low, high = number(f"{key}[0]", value[0]), number(f"{key}[1]", value[1])
    if not low < high:
        raise ConfigError(f"{key} must have low < high, got [{low}, {high}]")
    return low, high


def choice(key: str, value: Any, options: Sequence[str]) -> str:
    """``Choice(options)(key, value)``."""
    return Choice(tuple(options))(key, value)


def optional(check: Number | Choice, key: str, value: Any) -> Any:
    """``None`` as it is, anything else through ``check`` (the message then says null was allowed too).

    >>> optional(Number(gt=0, finite=False), "explorer.clamp", None) is None
    True
    >>> optional(Number(gt=0, finite=False), "explorer.clamp", float("-inf"))
    Traceback (most recent call last):
    ...
    torchparam.errors.ConfigError: explorer.clamp must be null or a number > 0, got -inf
    """
    if value is None:
        return None
    try:
        return check(key, value)
    except ConfigError:
        raise ConfigError(f"{key} must be null or {check.expected}, got {value!r}") from None


def hparams_of(module: nn.Module) -> Mapping[str, Number]:
    """The per-run hyper-parameters a module declares (``HPARAMS``), by buffer name."""
    return getattr(type(module), "HPARAMS", {})


def register_hparams(module: nn.Module, runs: int, prefix: str, **values: Any) -> None:
    """Check each declared hyper-parameter and register it on ``module`` as an ``[R]`` float buffer.

    Args:
        module: a module whose class declares ``HPARAMS``.
        runs: R.
        prefix: the config group, for messages (``"explorer"`` gives ``explorer.beta``).
        **values: name -> value; each name must be declared.
    """
    declared = hparams_of(module)
    for name, value in values.items():
        if name not in declared:
            raise TypeError(f"{type(module).__name__}.HPARAMS declares no {name!r}")
        module.register_buffer(name, torch.full((runs,), float(declared[name](f"{prefix}.{name}", value))))


def check_buffer(key: str, values: Tensor, check: Number) -> None:
    """Every entry of an ``[R]`` buffer meets ``check`` (after a sweep wrote it); names the first bad run.

    One pass on the device and one host synchronisation, whatever R.

    >>> check_buffer("explorer.tau1", torch.tensor([3.0, 0.0]), Number(gt=0))
    Traceback (most recent call last):
    ...
    torchparam.errors.ConfigError: explorer.tau1 must be a finite number > 0, got 0.0 in run 1
    """
    x = values.detach().reshape(-1).double()
    bad = torch.isnan(x)
    if check.finite or check.integer:
        bad |= torch.isinf(x)
    if check.integer:
        bad |= torch.isfinite(x) & (x != torch.round(x))
    for bound, fails in ((check.ge, x.lt), (check.gt, x.le), (check.le, x.gt), (check.lt, x.ge)):
        if bound is not None:
            bad |= fails(bound)
    if bool(bad.any()):
        run = int(bad.nonzero()[0, 0])
        raise ConfigError(f"{key} must be {check.expected}, got {values.reshape(-1)[run].item()!r} in run {run}")


def physical_memory() -> int | None:
    """Bytes of physical memory of this machine, or None where the system does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def available_memory() -> int | None:
    """Bytes this process could still allocate: the kernel's ``MemAvailable``, within the cgroup's limit if any.

    Falls back on the physical memory where ``/proc`` does not say; None where nothing does.
    """
    found = []
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
                    break
    except (OSError, ValueError, IndexError):
        pass
    try:  # cgroup v2: the container's limit less what it already uses
        with open("/sys/fs/cgroup/memory.max") as f:
            limit = f.read().strip()
        if limit != "max":
            with open("/sys/fs/cgroup/memory.current") as f:
                found.append(int(limit) - int(f.read().strip()))
    except (OSError, ValueError):
        pass
    return min(found) if found else physical_memory()


#: a state table may take at most 1 / MEMORY_SHARE of the memory available when it is built
MEMORY_SHARE = 2


def check_fits_memory(key: str, value: Any, nbytes: int, what: str, limit: int | None = None) -> None:
    """Refuse a setting whose tables (``nbytes``) cannot fit in memory, before anything is allocated.

    Allocating them would otherwise run until the kernel kills the process, with no message.

    Args:
        key: the config key that sets the size (``"explorer.states"``).
        value: its value, for the message.
        nbytes: bytes the tables would take.
        what: what they are, for the message (``"the memories of 2 runs x 16 states x 6 actions"``).
        limit: bytes allowed; default half of :func:`available_memory` (the rest of the run, its
            recorder and its temporaries, needs the other half; no check where it is unknown).

    >>> check_fits_memory("explorer.states", 10**9, 24 * 10**9, "tables", limit=16 * 10**9)
    Traceback (most recent call last):
    ...
    torchparam.errors.ConfigError: explorer.states=1000000000 needs 24.0 GB for tables, more than the limit of 16.0 GB
    """
    if limit is None:
        available, total = available_memory(), physical_memory()
        limit = None if available is None else available // MEMORY_SHARE
        name = ("the {} GB allowed, half of the " + (f"{available / 1e9:.1f}" if available else "?")
                + " GB of memory available" + (f" (this machine has {total / 1e9:.1f} GB)" if total else ""))
    else:
        name = "the limit of {} GB"
    if limit is not None and nbytes > limit:
        raise ConfigError(f"{key}={value!r} needs {nbytes / 1e9:.1f} GB for {what}, more than "
                          + name.format(f"{limit / 1e9:.1f}"))
