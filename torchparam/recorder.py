"""Trajectory buffers, filled a chunk of steps at a time, checked for non-finite values, saved as ``metrics.npz``."""

from __future__ import annotations

import math
from operator import attrgetter
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from torchparam.config import ConfigError

#: Quantities the summary is computed from: ``metrics.drop`` may not drop them.
NEEDED = ("reward", "engagement", "episode_return", "episode_length")

KEEPS = ("all", "mean")
#: the per-run quantities whose quantiles over runs ``keep="mean"`` keeps by default (each costs a sort per step)
QUANTILES_OF = ("engagement", "reward", "episode_return")
_version = attrgetter("_version")


class NonFinite(NamedTuple):
    """Where a watched value first became NaN or infinite."""

    name: str
    run: int
    step: int


class Recorder:
    """Keeps every recorded quantity of R runs over T steps, written without synchronising with the device.

    :meth:`record` only keeps references to a step's tensors; every ``chunk`` steps (and whenever the
    buffers are read) each quantity's pending steps are written with one ``torch.stack`` into a
    preallocated time-major buffer ``[T, R, ...]`` (per run) or ``[T, ...]`` (shared), allocated on the
    device of the value. So a step costs a few list appends, and a recorded tensor must not be written
    in place before its chunk is written (:meth:`flush` raises if one was). :attr:`buffers` and
    :meth:`arrays` show the run-major ``[R, T, ...]`` layout of ``metrics.npz``.

    While writing a chunk the recorder looks for NaN and infinite values in the quantities named in
    :attr:`watch` (one check per chunk): the first one found, by step then by the order of ``watch``,
    is kept in :attr:`non_finite`, and the chunk is kept only up to and including that step.

    With ``keep="mean"`` only reductions over runs are kept, so memory does not grow with R: for every
    per-run quantity ``x`` its per-step mean over runs as ``x`` ``[1, T, ...]`` (a "mean run", so
    logs and figures read it like one run; for float scalars the mean of the finite values, so that
    episode returns, NaN between episode ends, average the episodes that ended); for the float
    scalars named in ``quantiles_of`` also the ``quantiles`` over runs as ``x_q10``, ``x_q50``, ...
    ``[1, T]``; and, for summaries, per-run sums and counts of every float scalar's finite values
    over the segments in which the shared values stay constant (the phases of a schedule):
    ``x_segment_sum`` and ``x_segment_count``, segment-major ``[S * R]``, with ``segment_start``
    ``[S]`` (see :func:`per_run_means`).

    Args:
        runs: R.
        steps: T, the capacity.
        keep: ``"all"`` (every run's values, ``[R, T, ...]``) or ``"mean"`` (see above).
        quantiles: the quantiles over runs kept with ``keep="mean"``.
        quantiles_of: the quantities whose quantiles are kept.
        chunk: steps held before they are written (default: 64 for small R, fewer for large R,
            so that pending steps stay within about 2**16 values per quantity).
        drop: per-run quantities not to keep at all (``metrics.drop``; for memory with many runs). A
            name that the run does not record, or one the summary needs (:data:`NEEDED`), is refused
            at the first step. Dropped quantities are not seen by the finite guard.
    """

    def __init__(self, runs: int, steps: int, keep: str = "all", quantiles: Sequence[float] = (0.1, 0.5, 0.9),
                 quantiles_of: Sequence[str] = QUANTILES_OF, chunk: int | None = None, drop: Sequence[str] = ()):
        needed = sorted(set(drop) & set(NEEDED))
        if needed:
            raise ConfigError(f"metrics.drop cannot drop {needed}: the summary is computed from them")
        self.drop = frozenset(drop)
        if keep not in KEEPS:
            raise ValueError(f"metrics.keep must be one of {list(KEEPS)}, got {keep!r}")
        quantiles = [float(q) for q in quantiles]
        if any(not 0.0 <= q <= 1.0 for q in quantiles):
            raise ValueError(f"metrics.quantiles must lie in [0, 1], got {quantiles}")
        self.runs, self.steps, self.keep, self.quantiles = runs, steps, keep, quantiles
        self.quantiles_of = set(quantiles_of)
        self.chunk = chunk or max(1, min(64, 2**16 // runs))
        self.data: dict[str, Tensor] = {}  # time-major storage
        self.shared: set[str] = set()
        self.watch: tuple[str, ...] = ()
        self.non_finite: NonFinite | None = None
        self._pending: list[dict[str, Tensor]] = []
        self._versions: list[tuple[int, ...]] = []
        self._pending_shared: list[dict[str, Any]] = []
        self._t0 = self._t0_shared = 0
        # keep="mean": segments of constant shared values, and per-run sums and counts over each
        self._segment_start: list[int] = []
        self._segment_key: Any = None
        self._sums: dict[str, list[Tensor]] = {}
        self._counts: dict[str, list[Tensor]] = {}

    def record(self, t: int, values: dict[str, Tensor]) -> None:
        """Keep step t of every named per-run value (leading dimension R); written within ``chunk`` steps."""
        if self.drop:
            values = self._without_dropped(values)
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
        if self.keep == "mean":
            key = tuple(v if isinstance(v, (int, float)) else None for v in values.values())
            if key != self._segment_key or not self._segment_start:
                self._segment_start.append(t)
                self._segment_key = key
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
        self._commit(t0, n, {name: self._write(name, [values[name] for values in pending], t0) for name in names})

    def record_chunk(self, t0: int, chunks: dict[str, Tensor]) -> None:
        """Write steps ``[t0, t0 + n)`` of every named per-run value at once, each stacked ``[n, R, ...]``."""
        self.flush()
        if self.drop:
            chunks = self._without_dropped(chunks)
        n = len(next(iter(chunks.values())))
        written = {}
        for name, chunk in chunks.items():
            if name not in self.data:
                self._allocate(name, chunk[0], per_run=True)
            written[name] = chunk if self.keep == "mean" else self.data[name][t0:t0 + n].copy_(chunk)
        self._commit(t0, n, written)

    def _without_dropped(self, values: dict[str, Tensor]) -> dict[str, Tensor]:
        if not self.data and not self._pending:  # the first step: every dropped name must be a recorded one
            unknown = sorted(self.drop - set(values))
            if unknown:
                raise ConfigError(f"metrics.drop: {unknown} are not among the per-run quantities of this run: {sorted(values)}")
        return {k: v for k, v in values.items() if k not in self.drop}

    def _commit(self, t0: int, n: int, chunks: dict[str, Tensor]) -> None:
        """Look for non-finite values among the watched chunks, then reduce them (keep="mean")."""
        stop = n
        if self.watch and self.non_finite is None:
            found = _first_non_finite({k: chunks[k] for k in self.watch if k in chunks}, t0)
            if found is not None:
                self.non_finite, stop = found, found.step - t0 + 1
        if self.keep == "mean":
            self._reduce(chunks, t0, stop)

    def _write(self, name: str, column: list[Tensor], t0: int) -> Tensor:
        """Stack one quantity's pending steps ``[n, R, ...]`` (into its buffer when all runs are kept)."""
        buf = self.data.get(name)
        if buf is None:
            buf = self._allocate(name, column[0], per_run=True)
        if self.keep == "mean":
            return torch.stack(column)
        out = buf[t0:t0 + len(column)]
        torch.stack(column, out=out)
        return out

    def _flush_shared(self) -> None:
        pending, self._pending_shared = self._pending_shared, []
        if not pending:
            return
        t0 = self._t0_shared
        for name in pending[0]:
            column = [values[name] for values in pending]
            buf = self.data.get(name)
            if buf is None:
                buf = self._allocate(name, torch.as_tensor(column[0]), per_run=False)
            if all(isinstance(v, (int, float)) for v in column):
                buf[t0:t0 + len(column)] = torch.tensor(column, dtype=buf.dtype)
            else:
                torch.stack([torch.as_tensor(v, dtype=buf.dtype, device=buf.device) for v in column],
                            out=buf[t0:t0 + len(column)])

    def _allocate(self, name: str, value: Tensor, per_run: bool) -> Tensor:
        if per_run and (value.ndim == 0 or value.shape[0] != self.runs):
            raise ValueError(f"recorded value {name!r} must lead with the run axis {self.runs}, got {list(value.shape)}")
        fill = 0 if value.dtype in (torch.bool, torch.int64, torch.int32) else float("nan")
        if not per_run:
            shape = (self.steps, *value.shape)
        elif self.keep == "all":
            shape = (self.steps, self.runs, *value.shape[1:])
        else:  # the mean over runs, and quantiles of float scalars
            dtype = value.dtype if value.is_floating_point() else torch.float32
            buf = torch.full((self.steps, *value.shape[1:]), float("nan"), dtype=dtype, device=value.device)
            if value.is_floating_point() and value.ndim == 1:
                for q in self.quantiles if name in self.quantiles_of else ():
                    self.data[f"{name}_q{q * 100:g}"] = torch.full((self.steps,), float("nan"), dtype=dtype,
                                                                   device=value.device)
                self._sums[name], self._counts[name] = [], []
            self.data[name] = buf
            return buf
        buf = torch.full(shape, fill, dtype=value.dtype, device=value.device)
        self.data[name] = buf
        if not per_run:
            self.shared.add(name)
        return buf

    def _reduce(self, chunks: dict[str, Tensor], t0: int, stop: int) -> None:
        """keep="mean": per-step means (and quantiles) over runs, and per-run sums over segments."""
        starts = self._segment_start or [0]
        cuts = sorted({t0, t0 + stop, *(s for s in starts if t0 < s < t0 + stop)})
        for name, chunk in chunks.items():
            values = chunk[:stop] if chunk.is_floating_point() else chunk[:stop].float()
            if name not in self._sums:  # [n, R, ...] vectors and integers: the plain mean over runs
                self.data[name][t0:t0 + stop] = values.mean(1)
                continue
            finite = torch.isfinite(values)  # [n, R] float scalars: means of the finite values (episode returns)
            clean = torch.where(finite, values, 0.0)
            self.data[name][t0:t0 + stop] = clean.sum(1) / finite.sum(1)
            if name in self.quantiles_of and self.quantiles:
                qs = torch.tensor(self.quantiles, dtype=values.dtype, device=values.device)
                for q, row in zip(self.quantiles, torch.nanquantile(values, qs, dim=1)):
                    self.data[f"{name}_q{q * 100:g}"][t0:t0 + stop] = row
            sums, counts = self._sums[name], self._counts[name]
            for a, b in zip(cuts[:-1], cuts[1:]):
                segment = sum(s <= a for s in starts) - 1
                while len(sums) <= segment:
                    sums.append(torch.zeros(self.runs, dtype=torch.float64, device=values.device))
                    counts.append(torch.zeros(self.runs, dtype=torch.int64, device=values.device))
                sums[segment] += clean[a - t0:b - t0].sum(0, dtype=torch.float64)
                counts[segment] += finite[a - t0:b - t0].sum(0)

    @property
    def buffers(self) -> dict[str, Tensor]:
        """Every buffer as a view in the layout of ``metrics.npz`` (``[R, T, ...]`` per run, ``[T, ...]`` shared)."""
        self.flush()
        return {name: buf if name in self.shared else buf.transpose(0, 1) if self.keep == "all" else buf.unsqueeze(0)
                for name, buf in self.data.items()}

    def arrays_torch(self, upto: int | None = None, copy: bool = True) -> dict[str, Tensor]:
        """CPU tensors of the first ``upto`` steps (all by default), in the layout of ``metrics.npz``.

        Args:
            upto: the number of steps.
            copy: contiguous copies (the default); ``False`` returns views of buffers already on the
                CPU (steps before ``upto`` are never written again), saving a copy of every array,
                for example when the arrays are saved at the end of a run with many runs.
        """
        self.flush()
        upto = self.steps if upto is None else upto
        out = {}
        for name, buf in self.data.items():
            part = buf[:upto]
            if name not in self.shared:
                part = part.transpose(0, 1) if self.keep == "all" else part.unsqueeze(0)
            if copy or part.device.type != "cpu":
                part = part.to("cpu", memory_format=torch.contiguous_format, copy=True)
            out[name] = part
        if self.keep == "mean" and self._sums:
            out["segment_start"] = torch.tensor(self._segment_start or [0], dtype=torch.int64)
            for name in self._sums:
                for kind, parts in (("sum", self._sums[name]), ("count", self._counts[name])):
                    out[f"{name}_segment_{kind}"] = torch.cat(parts).cpu() if parts else torch.zeros(0)
        return out

    def arrays(self, upto: int | None = None, copy: bool = True) -> dict[str, np.ndarray]:
        """Numpy arrays of the first ``upto`` steps (all by default): copies, or read-only views with ``copy=False``."""
        out = {name: t.numpy() for name, t in self.arrays_torch(upto, copy).items()}
        if not copy:
            for arr in out.values():
                arr.flags.writeable = False
        return out

    def load(self, arrays: dict[str, Tensor], shared: set[str], device: torch.device | str = "cpu") -> None:
        """Refill the buffers from saved steps (for a resume; the capacity may have grown)."""
        self.data, self.shared, self._pending, self._versions, self._pending_shared = {}, set(), [], [], []
        sums = {name[:-len("_segment_sum")] for name in arrays if name.endswith("_segment_sum")}
        for name, saved in arrays.items():
            per_run = name not in shared
            if name == "segment_start" or any(name == f"{x}_segment_{kind}" for x in sums for kind in ("sum", "count")):
                continue
            if per_run and self.keep == "mean":
                saved = saved[0]  # the mean run
                per_run = False
            upto = saved.shape[1] if per_run else saved.shape[0]
            if upto == 0:
                continue
            if upto > self.steps:
                raise ValueError(f"resume: the checkpoint holds {upto} steps, more than steps={self.steps}")
            if self.keep == "mean" and name not in shared:
                fill = 0 if saved.dtype in (torch.bool, torch.int64, torch.int32) else float("nan")
                buf = self.data[name] = torch.full((self.steps, *saved.shape[1:]), fill, dtype=saved.dtype,
                                                   device=device)
            else:
                buf = self._allocate(name, (saved[:, 0] if per_run else saved[0]).to(device), per_run)
            buf[:upto] = (saved.transpose(0, 1) if per_run else saved).to(device)
        if sums:  # keep="mean": the per-run sums and counts over segments, and the segment in progress
            starts = arrays["segment_start"]
            self._segment_start = [int(s) for s in starts]
            for name in sums:
                for kind, into in (("sum", self._sums), ("count", self._counts)):
                    saved = arrays[f"{name}_segment_{kind}"].to(device).view(len(starts), -1)
                    into[name] = [row.clone() for row in saved]
            last = [self.data[name][len(arrays[name]) - 1].item() for name in self.data if name in self.shared]
            self._segment_key = tuple(last)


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


class RunMeans(NamedTuple):
    """Per-run means of one quantity, read from the arrays of either keep mode (see :func:`per_run_means`)."""

    per_run: np.ndarray  # [R] mean over all steps
    per_phase: list[np.ndarray]  # [R] mean over each phase
    phase_mean: list[float]  # mean over all runs and steps of each phase
    finite: int  # number of finite entries (for example episodes that ended)


def per_run_means(arrays: dict[str, np.ndarray], key: str, bounds: Sequence[int], nan: bool = False) -> RunMeans:
    """Per-run means of ``key`` over all steps and over each ``[bounds[i], bounds[i + 1])``, in either keep mode.

    Args:
        arrays: the contents of ``metrics.npz``.
        key: a per-run float scalar quantity.
        bounds: phase boundaries ``[0, ..., steps_done]``.
        nan: ignore NaN entries (episode returns); otherwise a plain mean (``keep="mean"`` always
            ignores them: it keeps sums of finite values).
    """
    mean = np.nanmean if nan else np.mean
    if f"{key}_segment_sum" not in arrays:  # every run kept
        values = arrays[key]
        phases = [values[:, a:b] for a, b in zip(bounds[:-1], bounds[1:])]
        return RunMeans(mean(values, axis=1), [mean(p, axis=1) for p in phases], [float(mean(p)) for p in phases],
                        int(np.isfinite(values).sum()))
    starts = arrays["segment_start"]
    sums = arrays[f"{key}_segment_sum"].reshape(len(starts), -1)
    counts = arrays[f"{key}_segment_count"].reshape(len(starts), -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_phase, overall = [], []
        for a, b in zip(bounds[:-1], bounds[1:]):
            inside = (starts >= a) & (starts < b)
            s, c = sums[inside].sum(0), counts[inside].sum(0)
            per_phase.append(s / c)
            overall.append(float(s.sum() / c.sum()) if c.sum() else math.nan)
        return RunMeans(sums.sum(0) / counts.sum(0), per_phase, overall, int(counts.sum()))


def run_count(arrays: dict[str, np.ndarray], key: str) -> int:
    """R, read from the arrays of either keep mode."""
    if f"{key}_segment_sum" in arrays:
        return len(arrays[f"{key}_segment_sum"]) // max(len(arrays["segment_start"]), 1)
    return int(arrays[key].shape[0])


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write arrays atomically (temporary file, then rename), loadable with numpy alone."""
    path = Path(path)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)

