"""Trajectory buffers, filled a chunk of steps at a time, checked for non-finite values, saved as ``metrics.npz``."""

from __future__ import annotations

import math
import mmap
import os
import re
import tempfile
import warnings
import weakref
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from operator import attrgetter
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchparam.atomic import write_atomically
from torchparam.errors import ConfigError

#: Quantities the summary is computed from: ``metrics.drop`` may not drop them.
NEEDED = ("reward", "engagement", "episode_return", "episode_length")

KEEPS = ("all", "mean")
#: where ``keep="all"`` keeps its buffers: in memory (:class:`FullStorage`), in raw files of a spool folder
#: (:class:`DiskStorage`), or on disk when the full buffers would exceed :data:`AUTO_DISK_BYTES`
STORES = ("memory", "disk", "auto")
#: ``store="auto"`` spools to disk when the full buffers of every per-run quantity, estimated at the first
#: write from the recorded shapes and ``steps``, exceed these bytes (1 GiB)
AUTO_DISK_BYTES = 2**30
#: the size of the pieces in which the spool is filled, read and copied into ``metrics.npz``
BLOCK_BYTES = 16 * 2**20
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


def _run_means(chunk: Tensor) -> Tensor:
    """The means over runs ``[n, ...]`` of a chunk ``[n, R, ...]``: of the non-NaN floats, float32 ones else."""
    return torch.nanmean(chunk, dim=1) if chunk.is_floating_point() else chunk.float().mean(1)


class _RunMeans:
    """Per-step means over runs ``[T, ...]`` of every per-run quantity, kept by the ``keep="all"`` storages.

    Reduced from each chunk as it is written, so that a reader of the means (a dashboard, a figure)
    need not read the full arrays. Floats average their non-NaN values (``np.nanmean(x, axis=0)`` in
    the same dtype, up to the order of the additions; an all-NaN step gives NaN), integers and
    booleans average as float32 (``x.mean(axis=0)``).
    """

    steps: int

    def __init__(self) -> None:
        self.mean: dict[str, Tensor] = {}

    def _reduce_means(self, name: str, chunk: Tensor, t0: int) -> None:
        """Steps ``[t0, t0 + n)`` of the means of ``name`` from its chunk ``[n, R, ...]``."""
        means = _run_means(chunk)
        buf = self.mean.get(name)
        if buf is None:
            buf = self.mean[name] = torch.full((self.steps, *means.shape[1:]), float("nan"), dtype=means.dtype,
                                               device=means.device)
        buf[t0:t0 + len(chunk)] = means

    def means(self, upto: int) -> dict[str, Tensor]:
        """The first ``upto`` steps as one "mean run" ``[1, upto, ...]`` (views)."""
        return {name: buf[:upto].unsqueeze(0) for name, buf in self.mean.items()}


class FullStorage(_RunMeans):
    """``keep="all"``: every run's values, in preallocated time-major buffers ``[T, R, ...]``.

    Args:
        runs: R.
        steps: T, the capacity.
    """

    keep = "all"

    def __init__(self, runs: int, steps: int):
        super().__init__()
        self.runs, self.steps = runs, steps
        self.data: dict[str, Tensor] = {}
        self._means_done = 0  # steps whose means over runs are reduced (lazily, see means())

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
        """The buffers already hold the chunks: their means are taken when asked (:meth:`means`), off the step loop."""

    def means(self, upto: int) -> dict[str, Tensor]:
        """Reduce the steps not reduced yet from the buffers, then the first ``upto`` steps (views)."""
        done = self._means_done
        if upto > done:
            for name, buf in self.data.items():
                for a, b in _blocks(upto - done, buf[0].numel() * buf.element_size()):
                    self._reduce_means(name, buf[done + a:done + b], done + a)
            self._means_done = upto
        return super().means(upto)

    def views(self, upto: int) -> dict[str, Tensor]:
        """The first ``upto`` steps, run-major ``[R, upto, ...]`` (views)."""
        return {name: buf[:upto].transpose(0, 1) for name, buf in self.data.items()}

    def close(self) -> None:
        """Nothing to release."""

    def summaries(self) -> dict[str, Tensor]:
        """No reductions beside the buffers."""
        return {}

    def state(self) -> dict[str, Any]:
        """No state beside the buffers."""
        return {}

    def load(self, arrays: Mapping[str, Tensor | np.ndarray], state: Mapping[str, Any],
             device: torch.device | str) -> None:
        """Refill the buffers (and the means) from saved run-major arrays ``[R, t, ...]``, one at a time."""
        self.data, self.mean, self._means_done = {}, {}, 0
        for name in arrays:
            saved = _tensor(arrays[name])
            if saved.shape[1]:
                buf = self._buffer(name, saved[:, 0].to(device))
                buf[:saved.shape[1]] = saved.transpose(0, 1).to(device)
            del saved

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

    means = views

    def close(self) -> None:
        """Nothing to release."""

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

    def load(self, arrays: Mapping[str, Tensor | np.ndarray], state: Mapping[str, Any],
             device: torch.device | str) -> None:
        """Refill the means and quantiles from saved ``[1, t, ...]`` arrays, the rest from :meth:`state`."""
        self.data = {}
        for name in arrays:
            saved = _tensor(arrays[name])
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


class _Spooled(NamedTuple):
    """One quantity's raw file: ``[*reversed(shape), T, R]`` in C order, the Fortran order of ``[R, T, *shape]``."""

    path: Path
    fd: int
    dtype: np.dtype
    shape: tuple[int, ...]  # of one run's value at one step

    @property
    def components(self) -> int:
        return math.prod(self.shape)


class DiskStorage(_RunMeans):
    """``keep="all"`` in raw files of a spool folder, so that memory stays the size of a chunk.

    Each per-run quantity ``[R, T, *shape]`` is one file, sized for all T steps when first written
    (sparse until written) and laid out ``[*reversed(shape), T, R]`` in C order: the Fortran order of
    ``[R, T, *shape]``. A chunk ``[n, R, *shape]`` is written as ``prod(shape)`` pieces ``[n, R]``;
    :meth:`views` are read-only ``np.memmap`` views ``[R, upto, *shape]`` of the files (Fortran-ordered
    pieces), which :func:`save_npz` copies into ``metrics.npz`` from the files, without transposing
    and without reading them into memory. Steps never written read as the memory storage's (NaN
    for floats, 0 otherwise). Per-step means over runs are kept in memory (see :class:`_RunMeans`).

    The folder holds nothing :func:`save_npz` has not copied into ``metrics.npz`` at the last
    checkpoint: :meth:`close` removes its files (and the folder, when empty), and so does the
    garbage collector, or the interpreter's exit, when :meth:`close` was not called.

    Args:
        runs: R.
        steps: T, the capacity.
        spool_dir: a folder of its own (created when first written; ``*.raw`` files left there by a
            killed process are removed); ``None``: a new temporary folder.
    """

    keep = "all"

    def __init__(self, runs: int, steps: int, spool_dir: Path | str | None = None):
        super().__init__()
        self.runs, self.steps = runs, steps
        self.dir = Path(tempfile.mkdtemp(prefix="torchparam-spool-")) if spool_dir is None else Path(spool_dir)
        self.data: dict[str, _Spooled] = {}
        self.filled: dict[str, int] = {}  # steps [0, filled) of each file were written (or filled)
        self.closed = False
        self._fds: list[int] = []
        self._paths: list[Path] = []
        self._cleared = False
        self._finalizer = weakref.finalize(self, _remove_spool, self.dir, self._fds, self._paths)

    def write(self, name: str, column: list[Tensor], t0: int) -> Tensor:
        """Stack one quantity's pending steps ``[n, R, ...]`` and append them to its file; the stacked chunk."""
        return self.write_chunk(name, torch.stack(column), t0)

    def write_chunk(self, name: str, chunk: Tensor, t0: int) -> Tensor:
        """Write steps ``[t0, t0 + n)`` stacked ``[n, R, ...]`` into the file; the chunk itself."""
        spooled = self._file(name, chunk[0])
        if t0 < 0 or t0 + len(chunk) > self.steps:
            raise ValueError(f"recorded steps [{t0}, {t0 + len(chunk)}) of {name!r} exceed steps={self.steps}")
        self._fill(name, t0)
        values = chunk.detach().cpu().numpy()
        self._put(spooled, np.ascontiguousarray(values.transpose(*range(values.ndim - 1, 1, -1), 0, 1)), t0)
        self.filled[name] = max(self.filled[name], t0 + len(chunk))
        return chunk

    def segment(self, t: int, values: Mapping[str, Any]) -> None:
        """Every step is kept: the shared values need no bookkeeping."""

    def reduce(self, chunks: dict[str, Tensor], t0: int, stop: int) -> None:
        """The files already hold the chunks: only their means over runs (of every written step)."""
        for name, chunk in chunks.items():
            self._reduce_means(name, chunk, t0)

    def arrays(self, upto: int) -> dict[str, np.ndarray]:
        """The first ``upto`` steps, run-major ``[R, upto, ...]``: read-only ``np.memmap`` views of the files."""
        self._check_open()
        out: dict[str, np.ndarray] = {}
        for name, spooled in self.data.items():
            self._fill(name, upto)
            if spooled.components == 0:
                out[name] = np.zeros((self.runs, upto, *spooled.shape), dtype=spooled.dtype)
                continue
            mm = np.memmap(spooled.path, dtype=spooled.dtype, mode="r",
                           shape=(*reversed(spooled.shape), self.steps, self.runs))
            out[name] = mm[..., :upto, :].T
        return out

    def views(self, upto: int) -> dict[str, Tensor]:
        """:meth:`arrays` as tensors that share their memory."""
        with warnings.catch_warnings():  # read-only memory: torch warns that writes would be undefined
            warnings.simplefilter("ignore", UserWarning)
            return {name: torch.from_numpy(view) for name, view in self.arrays(upto).items()}

    def summaries(self) -> dict[str, Tensor]:
        """No reductions beside the files."""
        return {}

    def state(self) -> dict[str, Any]:
        """No state beside the files (a checkpoint of either storage resumes into the other)."""
        return {}

    def load(self, arrays: Mapping[str, Tensor | np.ndarray], state: Mapping[str, Any],
             device: torch.device | str) -> None:
        """Refill the files (and the means) from saved run-major arrays ``[R, t, ...]``, a block of steps at a time.

        Each array is read once, in blocks of about :data:`BLOCK_BYTES`, so a ``np.memmap`` (a member
        of an uncompressed ``metrics.npz``) is never wholly in memory; a Fortran-ordered one (as
        :func:`save_npz` writes this storage's arrays) is read without transposing.
        """
        self._discard_files()
        self.data, self.filled, self.mean = {}, {}, {}
        for name in arrays:
            saved = arrays[name]
            if isinstance(saved, Tensor):
                saved = saved.detach().cpu().numpy()
            if not saved.shape[1]:
                continue
            first = torch.from_numpy(np.ascontiguousarray(saved[:, 0]))
            spooled = self._file(name, first)
            for a, b in _blocks(saved.shape[1], first.numel() * first.element_size()):
                block = saved[:, a:b]
                extents = _file_extents(block)  # a Fortran-ordered memmap: read from its file, not its pages
                pieces = np.ascontiguousarray(block.T) if extents is None else \
                    np.frombuffer(_read_extents(*extents), dtype=block.dtype).reshape(block.T.shape)
                self._put(spooled, pieces, a)
                chunk = torch.from_numpy(np.ascontiguousarray(pieces.T.swapaxes(0, 1))).to(device)
                self._reduce_means(name, chunk, a)
                del block, pieces, chunk
            self.filled[name] = saved.shape[1]
            del saved

    def close(self) -> None:
        """Remove the files (and the folder, when empty): the arrays are gone, the means stay."""
        self._finalizer()
        self.data, self.filled, self.closed = {}, {}, True

    def _check_open(self) -> None:
        if self.closed:
            raise RuntimeError(f"the recorder's spool {self.dir} was closed: its arrays are gone")

    def _file(self, name: str, value: Tensor) -> _Spooled:
        spooled = self.data.get(name)
        if spooled is not None:
            return spooled
        self._check_open()
        _check_run_axis(name, value, self.runs)
        try:
            dtype = np.dtype(torch.empty(0, dtype=value.dtype).numpy().dtype)
        except TypeError as error:
            raise TypeError(f"recorded value {name!r} of dtype {value.dtype} cannot be spooled to disk: numpy has "
                            "no such dtype (record another dtype, or use store='memory')") from error
        if not self._cleared:  # what a killed process left behind
            self.dir.mkdir(parents=True, exist_ok=True)
            for stale in self.dir.glob("*.raw"):
                stale.unlink(missing_ok=True)
            self._cleared = True
        path = self.dir / f"{len(self._paths)}_{re.sub(r'[^A-Za-z0-9_.-]', '_', name)}.raw"
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        self._fds.append(fd)
        self._paths.append(path)
        spooled = self.data[name] = _Spooled(path, fd, dtype, tuple(value.shape[1:]))
        os.ftruncate(fd, spooled.components * self.steps * self.runs * dtype.itemsize)
        self.filled[name] = 0
        return spooled

    def _put(self, spooled: _Spooled, pieces: np.ndarray, t0: int) -> None:
        """Write ``pieces`` ``[*reversed(shape), n, R]`` (C-contiguous) at step t0."""
        pieces = pieces.reshape(spooled.components, -1)
        step = self.runs * spooled.dtype.itemsize
        for k, piece in enumerate(pieces):
            _pwrite_all(spooled.fd, memoryview(piece.data).cast("B"), (k * self.steps + t0) * step)

    def _fill(self, name: str, upto: int) -> None:
        """Fill the steps ``[filled, upto)`` never written with NaN (floats; the rest reads 0 already)."""
        spooled, start = self.data[name], self.filled[name]
        if upto <= start:
            return
        if spooled.dtype.kind in "fc":
            for a, b in _blocks(upto - start, self.runs * spooled.dtype.itemsize, start):
                nan = np.full((spooled.components, b - a, self.runs), np.nan, dtype=spooled.dtype)
                self._put(spooled, nan, a)
        self.filled[name] = upto

    def _discard_files(self) -> None:
        _remove_spool(None, self._fds, self._paths)


def _remove_spool(folder: Path | None, fds: list[int], paths: list[Path]) -> None:
    """Close and remove a spool's files, then its folder if it is empty (``None``: keep the folder)."""
    while fds:
        try:
            os.close(fds.pop())
        except OSError:
            pass
    while paths:
        paths.pop().unlink(missing_ok=True)
    if folder is not None:
        try:
            folder.rmdir()
        except OSError:  # not empty (files of others), or already gone
            pass


def _pwrite_all(fd: int, data: memoryview, offset: int) -> None:
    while len(data):
        written = os.pwrite(fd, data, offset)
        data, offset = data[written:], offset + written


def _blocks(steps: int, step_bytes: int, start: int = 0) -> Iterable[tuple[int, int]]:
    """``[a, b)`` ranges covering steps ``[start, start + steps)``, each of about :data:`BLOCK_BYTES`."""
    size = max(1, BLOCK_BYTES // max(1, step_bytes))
    return ((a, min(a + size, start + steps)) for a in range(start, start + steps, size))


def _tensor(value: Tensor | np.ndarray) -> Tensor:
    """A tensor sharing the memory of ``value`` (a read-only memmap included, which torch would warn about)."""
    if isinstance(value, Tensor):
        return value
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.as_tensor(value)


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
    from ``keep`` and ``store``: :class:`FullStorage` (every run, ``[R, T, ...]`` in ``metrics.npz``,
    in memory), :class:`DiskStorage` (the same, in raw files of ``spool_dir``) or :class:`MeanStorage`
    (reductions over runs, ``[1, T, ...]``). Values shared by all runs are kept whole ``[T, ...]`` in
    memory in all three. :attr:`buffers` and :meth:`arrays` show the layout of ``metrics.npz``;
    :meth:`means` the per-step means over runs, which every storage keeps.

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
        store: where ``keep="all"`` keeps every run's steps: ``"memory"``, ``"disk"`` (raw files in
            ``spool_dir``, see :class:`DiskStorage`; memory then holds a chunk, the means and the shared
            values), or ``"auto"``: disk when the full buffers, estimated at the first write (or
            :meth:`load`) from the shapes and ``steps``, exceed :data:`AUTO_DISK_BYTES`. ``keep="mean"``
            is small and always in memory. Call :meth:`close` once the last ``metrics.npz`` is written.
        spool_dir: the folder of the disk storage's files (``None``: a temporary folder).

    >>> rec = Recorder(runs=2, steps=3)
    >>> for t in range(3):
    ...     rec.record(t, {"reward": torch.full((2,), float(t))})
    >>> rec.arrays()["reward"].tolist()
    [[0.0, 1.0, 2.0], [0.0, 1.0, 2.0]]
    """

    def __init__(self, runs: int, steps: int, keep: str = "all", quantiles: Sequence[float] = (0.1, 0.5, 0.9),
                 quantiles_of: Sequence[str] | None = None, chunk: int | None = None, drop: Sequence[str] = (),
                 store: str = "memory", spool_dir: Path | str | None = None):
        needed = sorted(set(drop) & set(NEEDED))
        if needed:
            raise ConfigError(f"metrics.drop cannot drop {needed}: the summary is computed from them")
        self.drop = frozenset(drop)
        if keep not in KEEPS:
            raise ConfigError(f"metrics.keep must be one of {list(KEEPS)}, got {keep!r}")
        if store not in STORES:
            raise ConfigError(f"metrics.store must be one of {list(STORES)}, got {store!r}")
        quantiles = [float(q) for q in quantiles]
        if any(not 0.0 <= q <= 1.0 for q in quantiles):
            raise ConfigError(f"metrics.quantiles must lie in [0, 1], got {quantiles}")
        # the defaults name the quantities of several tasks: only an explicit list must match this run's
        self._strict_quantiles = quantiles_of is not None and list(quantiles_of) != list(QUANTILES_OF)
        quantiles_of = QUANTILES_OF if quantiles_of is None else tuple(quantiles_of)
        self.runs, self.steps, self.keep, self.quantiles, self.quantiles_of = runs, steps, keep, quantiles, quantiles_of
        self.chunk = chunk or max(1, min(64, 2**16 // runs))
        self.store, self.spool_dir = store if keep == "all" else "memory", spool_dir
        self.storage: FullStorage | DiskStorage | MeanStorage
        if keep == "mean":
            self.storage = MeanStorage(runs, steps, quantiles, quantiles_of)
        else:
            self.storage = DiskStorage(runs, steps, spool_dir) if self.store == "disk" else FullStorage(runs, steps)
        self._undecided = self.store == "auto"  # the storage is chosen at the first write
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
        self._decide({name: value.shape for name, value in pending[0].items()},
                     {name: value.dtype for name, value in pending[0].items()})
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
        self._decide({name: c.shape[1:] for name, c in chunks.items()}, {name: c.dtype for name, c in chunks.items()})
        self._commit(t0, n, {name: self.storage.write_chunk(name, chunk, t0) for name, chunk in chunks.items()})

    def _decide(self, shapes: Mapping[str, Sequence[int]], dtypes: Mapping[str, torch.dtype | np.dtype]) -> None:
        """``store="auto"``: spool to disk if the full buffers of these per-step shapes ``[R, ...]`` are large."""
        if not self._undecided:
            return
        self._undecided = False
        itemsize = {name: torch.empty(0, dtype=d).element_size() if isinstance(d, torch.dtype) else np.dtype(d).itemsize
                    for name, d in dtypes.items()}
        if sum(self.steps * math.prod(shape) * itemsize[name] for name, shape in shapes.items()) > AUTO_DISK_BYTES:
            self.storage = DiskStorage(self.runs, self.steps, self.spool_dir)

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
        """Numpy arrays of the first ``upto`` steps (all by default): copies, or read-only views with ``copy=False``.

        With the disk storage the views of the per-run arrays are ``np.memmap`` views of its files
        (Fortran-ordered pieces, see :class:`DiskStorage`): reading one reads the disk (through the
        page cache), and :func:`save_npz` copies them file to file. Prefer :meth:`means` to
        averaging them over runs.
        """
        if not isinstance(self.storage, DiskStorage):
            out = {name: t.numpy() for name, t in self.arrays_torch(upto, copy).items()}
        else:
            self.flush()
            upto = self.steps if upto is None else upto
            out = {**{name: _numpy(buf[:upto], copy) for name, buf in self.shared_data.items()},
                   **{name: np.array(view, order="C") if copy else view
                      for name, view in self.storage.arrays(upto).items()}}
        if not copy:
            for arr in out.values():
                arr.flags.writeable = False
        return out

    def means(self, upto: int | None = None) -> dict[str, np.ndarray]:
        """Per-step means over runs of the first ``upto`` steps (all by default), laid out as ``keep="mean"``'s arrays.

        Every per-run quantity as one "mean run" ``[1, upto, ...]`` and the shared values ``[upto, ...]``
        (copies): what a dashboard or a figure of means needs, without reading the per-run arrays.
        With ``keep="all"`` the means are reduced from the buffers when first asked (in memory) or from
        each chunk as it is written (on disk) (floats: the mean
        of the non-NaN values, ``np.nanmean(x, axis=0)`` in the same dtype up to the order of the
        additions; integers and booleans: float32 means); with ``keep="mean"`` they are its own arrays
        (its quantiles included).

        >>> rec = Recorder(runs=2, steps=2)
        >>> rec.record(0, {"x": torch.tensor([1.0, float("nan")])})
        >>> rec.record(1, {"x": torch.tensor([1.0, 3.0])})
        >>> rec.means()["x"].tolist()
        [[1.0, 2.0]]
        """
        self.flush()
        upto = self.steps if upto is None else upto
        return {**{name: _numpy(buf[:upto], True) for name, buf in self.shared_data.items()},
                **{name: _numpy(mean, True) for name, mean in self.storage.means(upto).items()}}

    def close(self) -> None:
        """Release the storage: the disk storage removes its spool (call it once the last ``metrics.npz`` is written).

        The per-run arrays of the disk storage are gone afterwards (reading them raises
        ``RuntimeError``); :meth:`means` and the shared values stay. Nothing happens in memory.
        """
        self.flush()
        self.storage.close()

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
                arrays, such as ``x_segment_sum``, are read only without ``state``). Each is read once,
                one at a time, so a mapping that reads them when asked (with a ``header(name)`` giving
                ``(shape, dtype)`` without reading, as :func:`torchparam.checkpoint.read_steps` returns)
                is never wholly in memory: the disk storage streams ``np.memmap`` arrays block by block.
            shared: the names of the shared arrays.
            device: where the per-run buffers go (shared ones stay on the CPU, as when recorded).
            state: :meth:`state` of the recorder that was saved (``keep="mean"``: its segments and sums).
        """
        shared = set(shared)
        if state is None:  # the segments and sums from the arrays themselves
            state = _state_from_arrays({name: _tensor(a) for name, a in arrays.items()}, shared, self.runs)
        names = [name for name in state.get("names", arrays) if name in arrays]
        self._pending, self._versions, self._pending_shared, self._checked = [], [], [], True
        self.shared_data = {}
        for name in (name for name in names if name in shared):
            saved = _tensor(arrays[name])
            self._check_capacity(name, len(saved))
            buf = self.shared_data[name] = torch.full((self.steps, *saved.shape[1:]), _fill(saved.dtype),
                                                      dtype=saved.dtype)
            buf[:len(saved)] = saved
        per_run = _Lazy(arrays, [name for name in names if name not in shared])
        # a mapping that reads its arrays when asked (checkpoint.read_steps) tells their headers without reading
        header = getattr(arrays, "header", lambda name: (arrays[name].shape, arrays[name].dtype))
        shapes, dtypes = {}, {}
        for name in per_run:
            shape, dtypes[name] = header(name)
            self._check_capacity(name, shape[1])
            shapes[name] = (shape[0], *shape[2:])
        self._decide(shapes, dtypes)
        self.storage.load(per_run, state, device)

    def _check_capacity(self, name: str, upto: int) -> None:
        if upto > self.steps:
            raise ConfigError(f"resume: {name} holds {upto} steps, more than steps={self.steps}")


def _numpy(tensor: Tensor, copy: bool) -> np.ndarray:
    """A CPU tensor's numpy view, or a C-contiguous copy of any."""
    if copy or tensor.device.type != "cpu":
        tensor = tensor.to("cpu", memory_format=torch.contiguous_format, copy=True)
    return tensor.numpy()


class _Lazy(Mapping):
    """The named entries of a mapping, fetched only when read (a storage loads them one at a time)."""

    def __init__(self, source: Mapping[str, Any], names: Sequence[str]):
        self.source, self.names = source, list(names)

    def __getitem__(self, name: str) -> Any:
        if name not in self.names:
            raise KeyError(name)
        return self.source[name]

    def __iter__(self):
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)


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
    slower than the disk does. Each array is streamed into its ``.npy`` member (as ``np.savez`` does)
    in pieces of at most :data:`BLOCK_BYTES`; a ``np.memmap`` whose Fortran order is a series of
    contiguous runs of its file (the views of :class:`DiskStorage`) is written ``fortran_order`` and
    copied from the file with plain reads, so that neither a copy nor its mapped pages enter memory.

    Args:
        path: the ``.npz`` file.
        arrays: the arrays by name.
        compress: zlib-compress every array (as ``np.savez_compressed``).

    Raises:
        OutputError: naming the file, when it cannot be written (a full disk, a read-only folder); no
            temporary file is left behind, and an older file at ``path`` is kept.
    """
    write_atomically(Path(path), lambda f: _write_npz(f, arrays, compress))


def _write_npz(f: IO[bytes], arrays: Mapping[str, np.ndarray], compress: bool) -> None:
    """The members ``NAME.npy`` of an ``.npz`` archive, as ``np.savez`` (or ``np.savez_compressed``) writes them."""
    with zipfile.ZipFile(f, mode="w", compression=zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED,
                         allowZip64=True) as archive:
        for name, value in arrays.items():
            array = np.asanyarray(value)
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                extents = _file_extents(array)
                if extents is None:
                    np.lib.format.write_array(member, array, allow_pickle=True)
                else:
                    _copy_extents(member, array, *extents)


def _file_extents(array: np.ndarray) -> tuple[str, list[tuple[int, int]]] | None:
    """Where a ``np.memmap``'s Fortran order lies in its file: ``(file, [(offset, bytes), ...])``, or None.

    Only for an array that is not C-contiguous, with at least two axes, whose reversed-axes
    transpose is C-contiguous along its last two axes (``[..., T, R]`` pieces of a file).
    """
    if not isinstance(array, np.memmap) or array.filename is None or array.ndim < 2 or array.flags.c_contiguous:
        return None
    root: np.ndarray = array
    while isinstance(root.base, np.ndarray):
        root = root.base
    if not isinstance(root.base, mmap.mmap):
        return None
    start = root.__array_interface__["data"][0]
    pieces = array.T
    extents = []
    for index in np.ndindex(*pieces.shape[:-2]):
        piece = pieces[index]
        if not piece.flags.c_contiguous:
            return None
        extents.append((int(array.offset) + piece.__array_interface__["data"][0] - start, piece.nbytes))
    return str(array.filename), extents


def _read_extents(filename: str, extents: list[tuple[int, int]]) -> bytearray:
    """The bytes of a file's extents, one after the other."""
    out = bytearray(sum(size for _, size in extents))
    view, at = memoryview(out), 0
    with open(filename, "rb", buffering=0) as source:
        for offset, size in extents:
            source.seek(offset)
            while size:
                read = source.readinto(view[at:at + size])
                if not read:
                    raise OSError(f"{filename} ends before the recorded steps")
                at, size = at + read, size - read
    return out


def _copy_extents(member: IO[bytes], array: np.ndarray, filename: str, extents: list[tuple[int, int]]) -> None:
    """An ``.npy`` of ``array`` in Fortran order, its data copied from the file's extents, a block at a time."""
    header = {"descr": np.lib.format.dtype_to_descr(array.dtype), "fortran_order": True, "shape": array.shape}
    try:
        np.lib.format.write_array_header_1_0(member, header)
    except ValueError:  # a header beyond 64 KiB
        np.lib.format.write_array_header_2_0(member, header)
    block = bytearray(min(BLOCK_BYTES, max((size for _, size in extents), default=0)))
    with open(filename, "rb", buffering=0) as source:
        for offset, size in extents:
            source.seek(offset)
            while size:
                read = source.readinto(memoryview(block)[:min(size, len(block))])
                if not read:
                    raise OSError(f"{filename} ends before the recorded steps")
                member.write(memoryview(block)[:read])
                size -= read
