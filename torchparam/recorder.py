"""Preallocated trajectory buffers, written in place each step and saved as ``metrics.npz``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import Tensor


class Recorder:
    """Keeps every recorded quantity as a ``[R, T, ...]`` (per run) or ``[T, ...]`` (shared) buffer.

    Buffers are allocated on first use, on the device of the value, so the step loop never
    synchronises with the host; :meth:`arrays` copies them out once.

    Args:
        runs: R.
        steps: T, the capacity.
    """

    def __init__(self, runs: int, steps: int):
        self.runs, self.steps = runs, steps
        self.buffers: dict[str, Tensor] = {}
        self.shared: set[str] = set()

    def record(self, t: int, values: dict[str, Tensor]) -> None:
        """Write step t of every named per-run value (leading dimension R)."""
        for name, value in values.items():
            buf = self.buffers.get(name)
            if buf is None:
                buf = self._allocate(name, value, per_run=True)
            buf[:, t] = value

    def record_shared(self, t: int, values: dict[str, float | Tensor]) -> None:
        """Write step t of values shared by all runs (for example the optimal action)."""
        for name, value in values.items():
            value = torch.as_tensor(value)
            buf = self.buffers.get(name)
            if buf is None:
                buf = self._allocate(name, value, per_run=False)
            buf[t] = value

    def _allocate(self, name: str, value: Tensor, per_run: bool) -> Tensor:
        if per_run and (value.ndim == 0 or value.shape[0] != self.runs):
            raise ValueError(f"recorded value {name!r} must lead with the run axis {self.runs}, got {list(value.shape)}")
        shape = (self.runs, self.steps, *value.shape[1:]) if per_run else (self.steps, *value.shape)
        fill = 0 if value.dtype in (torch.bool, torch.int64, torch.int32) else float("nan")
        buf = torch.full(shape, fill, dtype=value.dtype, device=value.device)
        self.buffers[name] = buf
        if not per_run:
            self.shared.add(name)
        return buf

    def arrays_torch(self, upto: int | None = None) -> dict[str, Tensor]:
        """CPU tensor copies of the first ``upto`` steps (all by default)."""
        upto = self.steps if upto is None else upto
        return {name: (buf[:upto] if name in self.shared else buf[:, :upto]).cpu().clone()
                for name, buf in self.buffers.items()}

    def arrays(self, upto: int | None = None) -> dict[str, np.ndarray]:
        """Numpy copies of the first ``upto`` steps (all by default)."""
        return {name: t.numpy() for name, t in self.arrays_torch(upto).items()}

    def load(self, arrays: dict[str, Tensor], shared: set[str], device: torch.device | str = "cpu") -> None:
        """Refill the buffers from saved steps (for a resume; the capacity may have grown)."""
        self.buffers, self.shared = {}, set()
        for name, saved in arrays.items():
            per_run = name not in shared
            upto = saved.shape[1] if per_run else saved.shape[0]
            if upto == 0:
                continue
            if upto > self.steps:
                raise ValueError(f"resume: the checkpoint holds {upto} steps, more than steps={self.steps}")
            example = saved[:, 0] if per_run else saved[0]
            buf = self._allocate(name, example.to(device), per_run)
            if per_run:
                buf[:, :upto] = saved.to(device)
            else:
                buf[:upto] = saved.to(device)


def save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write arrays atomically (temporary file, then rename), loadable with numpy alone."""
    path = Path(path)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
