"""Schedules of the optimal (action, parameter) tuple of a non-stationary task."""

from __future__ import annotations

import bisect
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from torchparam.checks import integer, number
from torchparam.errors import ConfigError


def parse_action(value: Any, num_actions: int, where: str) -> int:
    """Read an action given as the paper's name (``"a6"``) or as a 0-based index (``5``).

    Raises:
        ConfigError: naming ``where``: not a name or an index, or outside the task's actions.
    """
    if isinstance(value, str) and value.lower().startswith("a") and value[1:].isdigit():
        index = int(value[1:]) - 1
    elif isinstance(value, int) and not isinstance(value, bool):
        index = value
    else:
        raise ConfigError(f"{where} must be an action name 'a1'..'a{num_actions}' or a 0-based index, got {value!r}")
    if not 0 <= index < num_actions:
        raise ConfigError(f"{where} must be one of a1..a{num_actions} (0-based 0..{num_actions - 1}): "
                          f"action {value!r} is outside the task's {num_actions} actions")
    return index


def _fields(entry: Any, keys: tuple[str, ...], where: str) -> tuple[Any, ...]:
    """The items of one entry, given as a mapping with exactly ``keys`` or a list of exactly that many items."""
    form = "[" + ", ".join(keys) + "]"
    if isinstance(entry, Mapping):
        if set(entry) != set(keys):
            raise ConfigError(f"{where} must be {form} or a mapping with exactly the keys {list(keys)}, got {entry!r}")
        return tuple(entry[k] for k in keys)
    if isinstance(entry, Sequence) and not isinstance(entry, str):
        if len(entry) != len(keys):
            raise ConfigError(f"{where} must be {form} ({len(keys)} items), got {list(entry)!r}")
        return tuple(entry)
    raise ConfigError(f"{where} must be {form} (a list or a mapping), got {entry!r}")


def _entries(entries: Any, form: str, where: str) -> list[Any]:
    if isinstance(entries, (str, Mapping)) or not isinstance(entries, Iterable):
        raise ConfigError(f"{where} must be a non-empty list of {form} entries, got {entries!r}")
    entries = list(entries)
    if not entries:
        raise ConfigError(f"{where} must be a non-empty list of {form} entries, got []")
    return entries


class Schedule:
    """Piecewise-constant optimal tuples: phase i holds ``(action_i, param_i)`` from ``start_i`` on.

    Build one with :meth:`explicit` (a list of ``(start, action, param)``) or :meth:`alternating`
    (tuples cycled every ``period`` steps).

    >>> s = Schedule.alternating([("a2", -50), ("a6", 50)], period=1000, num_actions=6)
    >>> s.at(999), s.at(1000)
    ((1, -50.0), (5, 50.0))
    """

    def __init__(self, starts: Sequence[int], actions: Sequence[int], params: Sequence[float],
                 period: int | None = None):
        self.starts, self.actions, self.params = list(starts), list(actions), [float(p) for p in params]
        self.period = period

    @classmethod
    def explicit(cls, entries: Iterable[Any], num_actions: int, where: str = "env.schedule") -> Schedule:
        """Phases from ``(start, action, param)`` entries: the first starts at step 0, starts increase strictly.

        Raises:
            ConfigError: naming the entry (``env.schedule[2]``) and the item that cannot work.
        """
        starts, actions, params = [], [], []
        for i, entry in enumerate(_entries(entries, "[start, action, param]", where)):
            start, action, param = _fields(entry, ("start", "action", "param"), f"{where}[{i}]")
            starts.append(integer(f"{where}[{i}].start", start, ge=0))
            actions.append(parse_action(action, num_actions, f"{where}[{i}].action"))
            params.append(number(f"{where}[{i}].param", param))
        if starts[0] != 0:
            raise ConfigError(f"{where}[0].start must be 0 (the first entry must start at step 0), got {starts[0]}")
        for i in range(1, len(starts)):
            if starts[i] <= starts[i - 1]:
                raise ConfigError(f"{where}[{i}].start must be > {starts[i - 1]} (start steps must increase "
                                  f"strictly), got {starts[i]}")
        return cls(starts, actions, params)

    @classmethod
    def alternating(cls, tuples: Iterable[Any], period: int, num_actions: int,
                    where: str = "env.alternate") -> Schedule:
        """Phases of ``period`` steps cycling through ``(action, param)`` tuples.

        Raises:
            ConfigError: naming the tuple (``env.alternate[1]``) or ``env.switch_period``.
        """
        period = integer("env.switch_period", period, ge=1)
        actions, params = [], []
        for i, entry in enumerate(_entries(tuples, "[action, param]", where)):
            action, param = _fields(entry, ("action", "param"), f"{where}[{i}]")
            actions.append(parse_action(action, num_actions, f"{where}[{i}].action"))
            params.append(number(f"{where}[{i}].param", param))
        return cls([i * period for i in range(len(actions))], actions, params, period=period)

    def phase(self, t: int) -> int:
        """Index of the phase that holds at step t (counting every repetition of a cycle)."""
        if self.period is not None:
            return t // self.period
        return bisect.bisect_right(self.starts, t) - 1  # the last start <= t

    def at(self, t: int) -> tuple[int, float]:
        """The optimal (0-based action, parameter) at step t."""
        i = self.phase(t)
        if self.period is not None:
            i %= len(self.actions)
        return self.actions[i], self.params[i]

    def switch_steps(self, steps: int) -> list[int]:
        """Steps in ``(0, steps)`` at which the optimal tuple changes."""
        if self.period:
            candidates: Iterable[int] = range(self.period, steps, self.period)
        else:
            candidates = [s for s in self.starts if 0 < s < steps]
        return [t for t in candidates if self.at(t) != self.at(t - 1)]

    def phases(self, steps: int) -> list[tuple[int, int]]:
        """``[start, stop)`` of every phase within the first ``steps`` steps."""
        bounds = [0, *self.switch_steps(steps), steps]
        return list(zip(bounds[:-1], bounds[1:]))
