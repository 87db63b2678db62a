"""Trajectory buffers, filled a chunk of steps at a time, checked for non-finite values, saved as ``metrics.npz``."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from operator import attrgetter
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchparam.errors import ConfigError, OutputError

#: Quantities the summary is computed from: ``metrics.drop`` may not drop them.
NEEDED = ("reward", "engagement", "episode_return", "episode_length")

KEEPS = ("all", "mean")
#: the per-run quantities whose quantiles over runs ``keep="mean"`` keeps by default (each costs a sort per step);
#: the ones a run does not record are skipped (episode returns belong to episodic tasks, engagement to the paper's)
QUANTILES_OF = ("engagement", "reward", "episode_return")
_version = attrgetter("_version")


class NonFinite(NamedTuple):
    """Where a watched value first became NaN or infinite."""

    name: str
    run: int
    step: int


def _fill(dtype: torch.dtype) -> float:
    """What unwritten steps hold: 0 for integers and booleans, NaN for floats."""
    return float("nan") if dtype.is_floating_point else 0


class FullStorage:
    """``keep="all"``: every run's values, in preallocated time-major buffers ``[T, R, ...]``.

    Args:
        runs: R.
        steps: T, the capacity.
    """

    keep = "all"

    def __init__(self, runs: int, steps: int):
        self.runs, self.steps = runs, steps
        self.data: dict[str, Tensor] = {}

    def write(self, name: str, column: list[Tensor], t0: int) -> Tensor:
        """Stack one quantity's pending steps into its buffer; the written ``[n, R, ...]`` view."""
        out = self._buffer(name, column[0])[t0:t0 + len(column)]
        torch.stack(column, out=out)
        return out

    def write_chunk(self, name: str, chunk: Tensor, t0: int) -> Tensor:
        """Copy steps ``[t0, t0 + n)`` stacked ``[n, R, ...]`` into the buffer; the written view."""
        return self._buffer(name, chunk[0])[t0:t0 + len(chunk)].copy_(chunk)

    def segment(self, t: int, values: Mapping[str, Any]) -> None:
        """Every step is kept: the shared values need no bookkeeping."""

    def reduce(self, chunks: dict[str, Tensor], t0: int, stop: int) -> None:
        """Nothing to reduce: the buffers already hold the chunk."""

    def views(self, upto: int) -> dict[str, Tensor]:
        """The first ``upto`` steps, run-major ``[R, upto, ...]`` (views)."""
        return {name: buf[:upto].transpose(0, 1) for name, buf in self.data.items()}

    def summaries(self) -> dict[str, Tensor]:
        """No reductions beside the buffers."""
        return {}

    def state(self) -> dict[str, Any]:
        """No state beside the buffers."""
        return {}

    def load(self, arrays: dict[str, Tensor], state: Mapping[str, Any], device: torch.device | str) -> None:
        """Refill the buffers from saved run-major arrays ``[R, t, ...]``."""
        self.data = {}
        for name, saved in arrays.items():
            if saved.shape[1]:
                self._buffer(name, saved[:, 0].to(device))[:saved.shape[1]] = saved.transpose(0, 1).to(device)

    def _buffer(self, name: str, value: Tensor) -> Tensor:
        buf = self.data.get(name)
        if buf is None:
            _check_run_axis(name, value, self.runs)
            buf = self.data[name] = torch.full((self.steps, *value.shape), _fill(value.dtype), dtype=value.dtype,
                                               device=value.device)
        return buf


class MeanStorage:
    """``keep="mean"``: reductions over runs, so that memory does not grow with R.

    For every per-run quantity ``x`` its per-step mean over runs ``[T, ...]`` (for float scalars the
    mean of the finite values, so that episode returns, NaN between episode ends, average the
    episodes that ended); for the float scalars named in ``quantiles_of`` the ``quantiles`` over runs
    as ``x_q10``, ``x_q50``, ... ``[T]``; and per-run sums and counts of every float scalar's finite
    values over the segments in which the shared values stay constant (the phases of a schedule).

    Args:
        runs: R.
        steps: T, the capacity.
        quantiles: the quantiles over runs.
        quantiles_of: the float scalars whose quantiles are kept.
    """

    keep = "mean"

    def __init__(self, runs: int, steps: int, quantiles: Sequence[float], quantiles_of: Sequence[str]):
        self.runs, self.steps, self.quantiles, self.quantiles_of = runs, steps, list(quantiles), set(quantiles_of)
        self.data: dict[str, Tensor] = {}  # per-step means [T, ...] and quantiles [T]
        self.segment_start: list[int] = []
        self.segment_key: tuple | None = None
        self.sums: dict[str, list[Tensor]] = {}  # float scalars: per segment, [R] sums and counts of finite values
        self.counts: dict[str, list[Tensor]] = {}

    def write(self, name: str, column: list[Tensor], t0: int) -> Tensor:
        """The pending steps stacked ``[n, R, ...]``, for :meth:`reduce`."""
        self._allocate(name, column[0])
        return torch.stack(column)

    def write_chunk(self, name: str, chunk: Tensor, t0: int) -> Tensor:
        """The chunk itself, for :meth:`reduce`."""
        self._allocate(name, chunk[0])
        return chunk

    def segment(self, t: int, values: Mapping[str, Any]) -> None:
        """Start a segment at step t when the shared numbers differ from the previous step's."""
        key = tuple(v if isinstance(v, (int, float)) else None for v in values.values())
        if key != self.segment_key or not self.segment_start:
            self.segment_start.append(t)
            self.segment_key = key

    def reduce(self, chunks: dict[str, Tensor], t0: int, stop: int) -> None:
        """Per-step means (and quantiles) over runs of steps ``[t0, t0 + stop)``, and per-run sums over segments."""
        starts = self.segment_start or [0]
        cuts = sorted({t0, t0 + stop, *(s for s in starts if t0 < s < t0 + stop)})
        for name, chunk in chunks.items():
            values = chunk[:stop] if chunk.is_floating_point() else chunk[:stop].float()
            if name not in self.sums:  # [n, R, ...] vectors and integers: the plain mean over runs
                self.data[name][t0:t0 + stop] = values.mean(1)
                continue
            finite = torch.isfinite(values)  # [n, R] float scalars: means of the finite values (episode returns)
            clean = torch.where(finite, values, 0.0)
            self.data[name][t0:t0 + stop] = clean.sum(1) / finite.sum(1)
            if name in self.quantiles_of and self.quantiles:
                qs = torch.tensor(self.quantiles, dtype=values.dtype, device=values.device)
                for q, row in zip(self.quantiles, torch.nanquantile(values, qs, dim=1)):
                    self.data[_quantile_name(name, q)][t0:t0 + stop] = row
            sums, counts = self.sums[name], self.counts[name]
            for a, b in zip(cuts[:-1], cuts[1:]):
                segment = sum(s <= a for s in starts) - 1
                while len(sums) <= segment:
                    sums.append(torch.zeros(self.runs, dtype=torch.float64, device=values.device))
                    counts.append(torch.zeros(self.runs, dtype=torch.int64, device=values.device))
                sums[segment] += clean[a - t0:b - t0].sum(0, dtype=torch.float64)
                counts[segment] += finite[a - t0:b - t0].sum(0)

    def views(self, upto: int) -> dict[str, Tensor]:
        """The first ``upto`` steps as one "mean run" ``[1, upto, ...]`` (views), read like one run."""
        return {name: buf[:upto].unsqueeze(0) for name, buf in self.data.items()}

    def summaries(self) -> dict[str, Tensor]:
        """``segment_start`` ``[S]`` and every float scalar's ``x_segment_sum``, ``x_segment_count`` ``[S * R]``."""
        if not self.sums:
            return {}
        out = {"segment_start": torch.tensor(self.segment_start or [0], dtype=torch.int64)}
        for name in self.sums:
            for kind, parts in (("sum", self.sums[name]), ("count", self.counts[name])):
                out[f"{name}_segment_{kind}"] = torch.cat(parts).cpu() if parts else torch.zeros(0)
        return out

    def state(self) -> dict[str, Any]:
        """What the arrays do not hold: the segments, their key, and the per-run sums and counts ``[S, R]``."""
        def stacked(parts: list[Tensor], dtype: torch.dtype) -> Tensor:
            return torch.stack(parts).cpu() if parts else torch.zeros(0, self.runs, dtype=dtype)

        return {"segment_start": list(self.segment_start),
                "segment_key": None if self.segment_key is None else list(self.segment_key),
                "sums": {name: stacked(parts, torch.float64) for name, parts in self.sums.items()},
                "counts": {name: stacked(parts, torch.int64) for name, parts in self.counts.items()}}

    def load(self, arrays: dict[str, Tensor], state: Mapping[str, Any], device: torch.device | str) -> None:
        """Refill the means and quantiles from saved ``[1, t, ...]`` arrays, the rest from :meth:`state`."""
        self.data = {}
        for name, saved in arrays.items():
            buf = self.data[name] = torch.full((self.steps, *saved.shape[2:]), _fill(saved.dtype), dtype=saved.dtype,
                                               device=device)
            buf[:saved.shape[1]] = saved[0].to(device)
        self.segment_start = [int(s) for s in state.get("segment_start", [])]
        key = state.get("segment_key")
        self.segment_key = None if key is None else tuple(key)
        self.sums = {name: [row.to(device).clone() for row in rows] for name, rows in state.get("sums", {}).items()}
        self.counts = {name: [row.to(device).clone() for row in rows] for name, rows in state.get("counts", {}).items()}

    def _allocate(self, name: str, value: Tensor) -> None:
        if name in self.data:
            return
        _check_run_axis(name, value, self.runs)
        dtype = value.dtype if value.is_floating_point() else torch.float32
        if value.is_floating_point() and value.ndim == 1:
            for q in self.quantiles if name in self.quantiles_of else ():
                self.data[_quantile_name(name, q)] = torch.full((self.steps,), float("nan"), dtype=dtype,
                                                                device=value.device)
            self.sums[name], self.counts[name] = [], []
        self.data[name] = torch.full((self.steps, *value.shape[1:]), float("nan"), dtype=dtype, device=value.device)


def _quantile_name(name: str, q: float) -> str:
    return f"{name}_q{q * 100:g}"


def _check_run_axis(name: str, value: Tensor, runs: int) -> None:
    if value.ndim == 0 or value.shape[0] != runs:
        raise ValueError(f"recorded value {name!r} must lead with the run axis {runs}, got {list(value.shape)}")


class Recorder:
    """Keeps every recorded quantity of R runs over T steps, written without synchronising with the device.

    :meth:`record` only keeps references to a step's tensors; every ``chunk`` steps (and whenever the
    buffers are read) each quantity's pending steps are written with one ``torch.stack``. So a step
    costs a few list appends, and a recorded tensor must not be written in place before its chunk is
    written (:meth:`flush` raises if one was). Where the per-run steps go is the storage, chosen once
    from ``keep``: :class:`FullStorage` (every run, ``[R, T, ...]`` in ``metrics.npz``) or
    :class:`MeanStorage` (reductions over runs, ``[1, T, ...]``). Values shared by all runs are kept
    whole ``[T, ...]`` in both. :attr:`buffers` and :meth:`arrays` show the layout of ``metrics.npz``.

    While writing a chunk the recorder looks for NaN and infinite values in the quantities named in
    :attr:`watch` (one check per chunk; any shape ``[R, ...]``): the first one found, by step then by
    the order of ``watch``, is kept in :attr:`non_finite`, and the chunk is kept only up to and
    including that step.

    Args:
        runs: R.
        steps: T, the capacity.
        keep: ``"all"`` (every run's values) or ``"mean"`` (see :class:`MeanStorage`).
        quantiles: the quantiles over runs kept with ``keep="mean"``.
        quantiles_of: the float scalars whose quantiles are kept (``metrics.quantiles_of``). A name
            that the run does not record as a float scalar is refused at the first step; of the
            default :data:`QUANTILES_OF`, those the run records.
        chunk: steps held before they are written (default: 64 for small R, fewer for large R,
            so that pending steps stay within about 2**16 values per quantity).
        drop: per-run quantities not to keep at all (``metrics.drop``; for memory with many runs). A
            name that the run does not record, or one the summary needs (:data:`NEEDED`), is refused
            at the first step. Dropped quantities are not seen by the finite guard.

    >>> rec = Recorder(runs=2, steps=3)
    >>> for t in range(3):
    ...     rec.record(t, {"reward": torch.full((2,), float(t))})
    >>> rec.arrays()["reward"].tolist()
    [[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]]
    """

    def __init__(self, runs: int, steps: int, keep: str = "all", quantiles: Sequence[float] = (0.1, 0.5, 0.9),
                 quantiles_of: Sequence[str] | None = None, chunk: int | None = None, drop: Sequence[str] = ()):
        needed = sorted(set(drop) & set(NEEDED))
        if needed:
            raise ConfigError(f"metrics.drop cannot drop {needed}: the summary is computed from them")
        self.drop = frozenset(drop)
        if keep not in KEEPS:
            raise ConfigError(f"metrics.keep must be one of {list(KEEPS)}, got {keep!r}")
        quantiles = [float(q) for q in quantiles]
        if any(not 0.0 <= q <= 1.0 for q in quantiles):
            raise ConfigError(f"metrics.quantiles must lie in [0, 1], got {quantiles}")
        # the defaults name the quantities of several tasks: only an explicit list must match this run's
        self._strict_quantiles = quantiles_of is not None and list(quantiles_of) != list(QUANTILES_OF)
        quantiles_of = QUANTILES_OF if quantiles_of is None else tuple(quantiles_of)
        self.runs, self.steps, self.keep, self.quantiles, self.quantiles_of = runs, steps, keep, quantiles, quantiles_of
        self.chunk = chunk or max(1, min(64, 2**16 // runs))
        self.storage: FullStorage | MeanStorage = (FullStorage(runs, steps) if keep == "all" else
                                                   MeanStorage(runs, steps, quantiles, quantiles_of))
        self.shared_data: dict[str, Tensor] = {}  # [T, ...], whatever the storage
        self.watch: tuple[str, ...] = ()
        self.non_finite: NonFinite | None = None
        self._checked = False  # the names of the first step were checked against drop and quantiles_of
        self._pending: list[dict[str, Tensor]] = []
        self._versions: list[tuple[int, ...]] = []
        self._pending_shared: list[dict[str, Any]] = []
        self._t0 = self._t0_shared = 0

    @property
    def shared(self) -> set[str]:
        """The names of the values shared by all runs."""
        return set(self.shared_data)

    def record(self, t: int, values: dict[str, Tensor]) -> None:
        """Keep step t of every named per-run value (leading dimension R); written within ``chunk`` steps."""
        values = self._checked_names(values)
        if self._pending and (t != self._t0 + len(self._pending) or values.keys() != self._pending[0].keys()):
            self.flush()
        if not self._pending:
            self._t0 = t
        self._pending.append(values)
        self._versions.append(tuple(map(_version, values.values())))
        if len(self._pending) >= self.chunk:
            self.flush()

    def record_shared(self, t: int, values: dict[str, float | Tensor]) -> None:
        """Keep step t of values shared by all runs (for example the optimal action)."""
        if self._pending_shared and (t != self._t0_shared + len(self._pending_shared)
                                     or values.keys() != self._pending_shared[0].keys()):
            self._flush_shared()
        if not self._pending_shared:
            self._t0_shared = t
        self._pending_shared.append(values)
        self.storage.segment(t, values)
        if len(self._pending_shared) >= self.chunk:
            self._flush_shared()

    def flush(self) -> None:
        """Write the pending steps into the buffers (and look for non-finite values among the watched ones)."""
        self._flush_shared()
        pending, versions, self._pending, self._versions = self._pending, self._versions, [], []
        if not pending:
            return
        t0, n = self._t0, len(pending)
        names = list(pending[0])
        for i, (values, before) in enumerate(zip(pending, versions)):
            if tuple(map(_version, values.values())) != before:
                changed = next(k for k, v, b in zip(names, values.values(), before) if v._version != b)
                raise RuntimeError(f"recorded value {changed!r} of step {t0 + i} was written in place before it "
                                   "was saved; record a copy (for example .clone())")
        self._commit(t0, n, {name: self.storage.write(name, [values[name] for values in pending], t0)
                             for name in names})

    def record_chunk(self, t0: int, chunks: dict[str, Tensor]) -> None:
        """Write steps ``[t0, t0 + n)`` of every named per-run value at once, each stacked ``[n, R, ...]``."""
        self.flush()
        chunks = self._checked_names(chunks, stacked=True)
        n = len(next(iter(chunks.values())))
        self._commit(t0, n, {name: self.storage.write_chunk(name, chunk, t0) for name, chunk in chunks.items()})

    def _checked_names(self, values: dict[str, Tensor], stacked: bool = False) -> dict[str, Tensor]:
        """At the first step, refuse ``metrics.drop`` and ``metrics.quantiles_of`` names the run does not record."""
        if not self._checked:
            self._checked = True
            unknown = sorted(self.drop - set(values))
            if unknown:
                raise ConfigError(f"metrics.drop: {unknown} are not among the per-run quantities of this run: "
                                  f"{sorted(values)}")
            scalars = sorted(name for name, v in values.items() if name not in self.drop and v.is_floating_point()
                             and v.ndim == 1 + stacked)
            unknown = sorted(set(self.quantiles_of) - set(scalars))
            if unknown and self._strict_quantiles:
                raise ConfigError(f"metrics.quantiles_of: {unknown} are not among the per-run float scalars of this "
                                  f"run: {scalars}")
        return {k: v for k, v in values.items() if k not in self.drop} if self.drop else values

    def _commit(self, t0: int, n: int, chunks: dict[str, Tensor]) -> None:
        """Look for non-finite values among the watched chunks, then let the storage reduce them."""
        stop = n
        if self.watch and self.non_finite is None:
            found = _first_non_finite({k: chunks[k] for k in self.watch if k in chunks}, t0)
            if found is not None:
                self.non_finite, stop = found, found.step - t0 + 1
        self.storage.reduce(chunks, t0, stop)

    def _flush_shared(self) -> None:
        pending, self._pending_shared = self._pending_shared, []
        if not pending:
            return
        t0 = self._t0_shared
        for name in pending[0]:
            column = [values[name] for values in pending]
            buf = self.shared_data.get(name)
            if buf is None:
                first = torch.as_tensor(column[0])
                buf = self.shared_data[name] = torch.full((self.steps, *first.shape), _fill(first.dtype),
                                                          dtype=first.dtype, device=first.device)
            if all(isinstance(v, (int, float)) for v in column):
                buf[t0:t0 + len(column)] = torch.tensor(column, dtype=buf.dtype)
            else:
                torch.stack([torch.as_tensor(v, dtype=buf.dtype, device=buf.device) for v in column],
                            out=buf[t0:t0 + len(column)])

    def _views(self, upto: int) -> dict[str, Tensor]:
        return {**{name: buf[:upto] for name, buf in self.shared_data.items()}, **self.storage.views(upto)}

    @property
    def buffers(self) -> dict[str, Tensor]:
        """Every buffer as a view in the layout of ``metrics.npz`` (``[R, T, ...]`` per run, ``[T, ...]`` shared)."""
        self.flush()
        return self._views(self.steps)

    def arrays_torch(self, upto: int | None = None, copy: bool = True) -> dict[str, Tensor]:
        """CPU tensors of the first ``upto`` steps (all by default), in the layout of ``metrics.npz``.

        Args:
            upto: the number of steps.
            copy: contiguous copies (the default); ``False`` returns views of buffers already on the
                CPU (steps before ``upto`` are never written again), saving a copy of every array,
                for example when the arrays are saved at the end of a run with many runs.
        """
        self.flush()
        out = {}
        for name, part in self._views(self.steps if upto is None else upto).items():
            if copy or part.device.type != "cpu":
                part = part.to("cpu", memory_format=torch.contiguous_format, copy=True)
            out[name] = part
        return {**out, **self.storage.summaries()}

    def arrays(self, upto: int | None = None, copy: bool = True) -> dict[str, np.ndarray]:
        """Numpy arrays of the first ``upto`` steps (all by default): copies, or read-only views with ``copy=False``."""
        out = {name: t.numpy() for name, t in self.arrays_torch(upto, copy).items()}
        if not copy:
            for arr in out.values():
                arr.flags.writeable = False
        return out

    def state(self) -> dict[str, Any]:
        """The small state a checkpoint holds beside ``metrics.npz``: which arrays are buffers, and the storage's own.

        Every value is a plain container, string, number or tensor (loadable with ``weights_only``).
        """
        self.flush()
        return {"keep": self.keep, "names": [*self.shared_data, *self.storage.data],
                "shared": sorted(self.shared_data), **self.storage.state()}

    def load(self, arrays: Mapping[str, Tensor | np.ndarray], shared: set[str] | Sequence[str],
             device: torch.device | str = "cpu", state: Mapping[str, Any] | None = None) -> None:
        """Refill the buffers from saved steps (for a resume; the capacity may have grown).

        Args:
            arrays: the recorder's arrays of the steps done, in the layout of ``metrics.npz`` (other
                arrays, such as ``x_segment_sum``, are read only without ``state``).
            shared: the names of the shared arrays.
            device: where the per-run buffers go (shared ones stay on the CPU, as when recorded).
            state: :meth:`state` of the recorder that was saved (``keep="mean"``: its segments and sums).
        """
        tensors = {name: torch.as_tensor(a) for name, a in arrays.items()}
        shared = set(shared)
        if state is None:  # the segments and sums from the arrays themselves
            state = _state_from_arrays(tensors, shared, self.runs)
        names = [name for name in state.get("names", tensors) if name in tensors]
        self._pending, self._versions, self._pending_shared, self._checked = [], [], [], True
        self.shared_data = {}
        for name in (name for name in names if name in shared):
            saved = tensors[name]
            self._check_capacity(name, len(saved))
            buf = self.shared_data[name] = torch.full((self.steps, *saved.shape[1:]), _fill(saved.dtype),
                                                      dtype=saved.dtype)
            buf[:len(saved)] = saved
        per_run = {name: tensors[name] for name in names if name not in shared}
        for name, saved in per_run.items():
            self._check_capacity(name, saved.shape[1])
        self.storage.load(per_run, state, device)

    def _check_capacity(self, name: str, upto: int) -> None:
        if upto > self.steps:
            raise ConfigError(f"resume: {name} holds {upto} steps, more than steps={self.steps}")


def _state_from_arrays(arrays: dict[str, Tensor], shared: set[str], runs: int) -> dict[str, Any]:
    """The storage state of arrays that hold their own segment sums (``metrics.npz`` of ``keep="mean"``)."""
    sums = [name[:-len("_segment_sum")] for name in arrays if name.endswith("_segment_sum")]
    if not sums:
        return {"names": list(arrays)}
    starts = [int(s) for s in arrays["segment_start"]]
    extra = {"segment_start", *(f"{x}_segment_{kind}" for x in sums for kind in ("sum", "count"))}
    last = [arrays[name][-1].item() for name in arrays if name in shared and len(arrays[name])]
    return {"names": [name for name in arrays if name not in extra], "segment_start": starts,
            "segment_key": last or None,
            "sums": {x: arrays[f"{x}_segment_sum"].view(len(starts), -1) for x in sums},
            "counts": {x: arrays[f"{x}_segment_count"].view(len(starts), -1) for x in sums}}


def _first_non_finite(chunks: dict[str, Tensor], t0: int) -> NonFinite | None:
    """The first NaN or infinite entry of the ``[n, R, ...]`` chunks: earliest step, then order, then run."""
    chunks = {name: c for name, c in chunks.items() if c.is_floating_point()}
    if not chunks:
        return None
    # a sum is finite if every entry is (NaN and inf propagate): one fast pass and one synchronisation per
    # chunk; a sum that overflows only sends the search below looking, and it finds nothing
    if bool(torch.isfinite(torch.stack([c.sum(dtype=torch.float32) for c in chunks.values()])).all()):
        return None
    ok = torch.stack([torch.isfinite(c).flatten(1).all(1) for c in chunks.values()])  # [quantity, step]
    if bool(ok.all()):
        return None
    step = int((~ok).any(0).nonzero()[0])
    which = int((~ok[:, step]).nonzero()[0])
    name, chunk = list(chunks.items())[which]
    run = int((~torch.isfinite(chunk[step]).reshape(chunk.shape[1], -1).all(1)).nonzero()[0])
    return NonFinite(name, run, t0 + step)


def save_npz(path: Path, arrays: Mapping[str, np.ndarray], compress: bool = False) -> None:
    """Write arrays atomically (temporary file, fsync, then rename), loadable with numpy alone.

    Uncompressed by default: trajectories of floats barely compress, and zlib writes them ten times
    slower than the disk does.

    Args:
        path: the ``.npz`` file.
        arrays: the arrays by name.
        compress: zlib-compress every array (``np.savez_compressed``).

    Raises:
        OutputError: naming the file, when it cannot be written (a full disk, a read-only folder); no
            temporary file is left behind, and an older file at ``path`` is kept.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        try:
            with open(tmp, "wb") as f:
                save: Callable[..., None] = np.savez_compressed if compress else np.savez  # each array by its name
                save(f, **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    except OSError as error:
        raise OutputError(f"cannot write {path}: {error.strerror or error}") from error
