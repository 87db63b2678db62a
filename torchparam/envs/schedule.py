"""Schedules of the optimal (action, parameter) tuple of a non-stationary task."""

from __future__ import annotations

from typing import Any, Iterable, Mapping, Sequence


def parse_action(value: Any, num_actions: int, where: str) -> int:
    """Read an action given as the paper's name (``"a6"``) or as a 0-based index (``5``)."""
    if isinstance(value, str) and value.lower().startswith("a") and value[1:].isdigit():
        index = int(value[1:]) - 1
    elif isinstance(value, int) and not isinstance(value, bool):
        index = value
    else:
        raise ValueError(f"{where}: an action is a name 'a1'..'a{num_actions}' or a 0-based index, got {value!r}")
    if not 0 <= index < num_actions:
        raise ValueError(f"{where}: action {value!r} is outside the task's {num_actions} actions (a1..a{num_actions})")
    return index


def _field(entry: Any, key: str, position: int, where: str) -> Any:
    if isinstance(entry, Mapping):
        if key not in entry:
            raise ValueError(f"{where}: entry {dict(entry)} has no {key!r}")
        return entry[key]
    if isinstance(entry, Sequence) and not isinstance(entry, str):
        return entry[position]
    raise ValueError(f"{where}: an entry is a mapping or a list, got {entry!r}")


class Schedule:
    """Piecewise-constant optimal tuples: phase i holds ``(action_i, param_i)`` from ``start_i`` on.

    Build one with :meth:`explicit` (a list of ``(start, action, param)``) or :meth:`alternating`
    (tuples cycled every ``period`` steps).

    >>> s = Schedule.alternating([("a2", -50), ("a6", 50)], period=1000, num_actions=6)
    >>> s.at(999), s.at(1000)
    ((1, -50.0), (5, 50.0))
    """

    def __init__(self, starts: Sequence[int], actions: Sequence[int], params: Sequence[float], period: int | None = None):
        self.starts, self.actions, self.params = list(starts), list(actions), [float(p) for p in params]
        self.period = period

    @classmethod
    def explicit(cls, entries: Iterable[Any], num_actions: int, where: str = "env.schedule") -> "Schedule":
        entries = list(entries)
        if not entries:
            raise ValueError(f"{where}: needs at least one (start, action, param) entry, got none")
        starts = [int(_field(e, "start", 0, where)) for e in entries]
        actions = [parse_action(_field(e, "action", 1, where), num_actions, where) for e in entries]
        params = [float(_field(e, "param", 2, where)) for e in entries]
        if starts[0] != 0:
            raise ValueError(f"{where}: the first entry must start at step 0, got {starts[0]}")
        if any(b <= a for a, b in zip(starts, starts[1:])):
            raise ValueError(f"{where}: start steps must increase strictly, got {starts}")
        return cls(starts, actions, params)

    @classmethod
    def alternating(cls, tuples: Iterable[Any], period: int, num_actions: int, where: str = "env.alternate") -> "Schedule":
        tuples = list(tuples)
        if not tuples:
            raise ValueError(f"{where}: needs at least one (action, param) tuple, got none")
        if not isinstance(period, int) or period < 1:
            raise ValueError(f"env.switch_period must be a positive integer, got {period!r}")
        actions = [parse_action(_field(e, "action", 0, where), num_actions, where) for e in tuples]
        params = [float(_field(e, "param", 1, where)) for e in tuples]
        return cls([i * period for i in range(len(tuples))], actions, params, period=period)

    def phase(self, t: int) -> int:
        """Index of the phase that holds at step t (counting every repetition of a cycle)."""
        if self.period is not None:
            return t // self.period
        return max(i for i, s in enumerate(self.starts) if s <= t)

    def at(self, t: int) -> tuple[int, float]:
        """The optimal (0-based action, parameter) at step t."""
        i = self.phase(t)
        if self.period is not None:
            i %= len(self.actions)
        return self.actions[i], self.params[i]

    def switch_steps(self, steps: int) -> list[int]:
        """Steps in ``(0, steps)`` at which the optimal tuple changes."""
        candidates = range(self.period, steps, self.period) if self.period else [s for s in self.starts if 0 < s < steps]
        return [t for t in candidates if self.at(t) != self.at(t - 1)]

    def phases(self, steps: int) -> list[tuple[int, int]]:
        """``[start, stop)`` of every phase within the first ``steps`` steps."""
        bounds = [0, *self.switch_steps(steps), steps]
        return list(zip(bounds[:-1], bounds[1:]))
