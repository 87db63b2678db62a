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
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import torch
from torch import Tensor, nn

from torchparam.errors import ConfigError


def _fmt(x: float) -> str:
    return f"{x:g}"


@dataclass(frozen=True)
class Number:
    """A real number (finite unless ``finite=False``), optionally an integer, within bounds.

    >>> Number(ge=0)("explorer.beta", 4)
    4.0
    >>> Number(gt=0, le=1).expected
    'a finite number in (0, 1]'
    >>> Number(ge=0)("explorer.beta", -1)
    Traceback (most recent call last):
    ...
    torchparam.errors.ConfigError: explorer.beta must be a finite number >= 0, got -1
    """

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    integer: bool = False
    finite: bool = True

    @property
    def expected(self) -> str:
        kind = "an integer" if self.integer else "a finite number" if self.finite else "a number (not NaN)"
        low = (self.ge, "[") if self.ge is not None else (self.gt, "(") if self.gt is not None else None
        high = (self.le, "]") if self.le is not None else (self.lt, ")") if self.lt is not None else None
        if low and high:
            return f"{kind} in {low[1]}{_fmt(low[0])}, {_fmt(high[0])}{high[1]}"
        if low:
            return f"{kind} {'>=' if low[1] == '[' else '>'} {_fmt(low[0])}"
        if high:
            return f"{kind} {'<=' if high[1] == ']' else '<'} {_fmt(high[0])}"
        return kind

    def ok(self, x: float) -> bool:
        return not ((self.ge is not None and not x >= self.ge) or (self.gt is not None and not x > self.gt)
                    or (self.le is not None and not x <= self.le) or (self.lt is not None and not x < self.lt))

    def __call__(self, key: str, value: Any) -> Any:
        """The checked value (an ``int`` for integers, else a ``float``); :class:`ConfigError` otherwise."""
        bad = isinstance(value, bool) or not isinstance(value, numbers.Real)
        if not bad and self.integer:
            bad = not float(value).is_integer() if math.isfinite(float(value)) else True
        if not bad:
            x = float(value)
            bad = math.isnan(x) or (self.finite and math.isinf(x)) or not self.ok(x)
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


def choice(key: str, value: Any, options: Sequence[str]) -> str:
    """``Choice(options)(key, value)``."""
    return Choice(tuple(options))(key, value)


def optional(check: Number | Choice, key: str, value: Any) -> Any:
    """``None`` as it is, anything else through ``check``."""
    return None if value is None else check(key, value)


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
    """Every entry of an ``[R]`` buffer meets ``check`` (after a sweep wrote it); names the first bad run."""
    bad = [i for i, x in enumerate(values.tolist()) if not _passes(check, x)]
    if bad:
        raise ConfigError(f"{key} must be {check.expected}, got {values[bad[0]].item()!r} in run {bad[0]}")


def _passes(check: Number, x: float) -> bool:
    try:
        check("", x)
    except ConfigError:
        return False
    return True
