"""Hyper-parameter grids on the run axis: every combination gets its own block of runs in one process."""

from __future__ import annotations

import itertools
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import nn

from torchparam.config import ConfigError


def combinations(sweep: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """All combinations of a grid ``{key: [values]}``, in row-major order (the last key varies fastest)."""
    if not sweep:
        return [{}]
    for key, values in sweep.items():
        if not isinstance(values, Sequence) or isinstance(values, str) or len(values) == 0:
            raise ConfigError(f"sweep.{key} must be a non-empty list of values, got {values!r}")
    keys = list(sweep)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(sweep[k] for k in keys))]


def apply(modules: Mapping[str, nn.Module], combos: list[dict[str, Any]], runs_per_combo: int) -> dict[str, np.ndarray]:
    """Give runs ``[i * runs_per_combo, (i + 1) * runs_per_combo)`` the values of combination i.

    Args:
        modules: ``{"agent": agent, "explorer": explorer}``; keys are ``GROUP.NAME`` where NAME is an
            ``[R]`` buffer of that module (its per-run hyper-parameters).
        combos: from :func:`combinations`.
        runs_per_combo: the config's ``runs``.

    Returns:
        ``{"sweep_GROUP.NAME": [R] values}``, to store beside the trajectories.

    Raises:
        ConfigError: naming a key that is not a per-run hyper-parameter.
    """
    out: dict[str, np.ndarray] = {}
    for key in combos[0]:
        group, _, name = key.partition(".")
        module = modules.get(group)
        buffers = dict(module.named_buffers()) if module is not None else {}
        runs = len(combos) * runs_per_combo
        per_run = sorted(n for n, b in buffers.items() if "." not in n and b.ndim == 1 and b.shape[0] == runs
                         and b.is_floating_point())
        if name not in per_run:
            raise ConfigError(f"sweep.{key}: not a per-run hyper-parameter; those of {group!r} are {per_run}")
        values = torch.tensor([float(c[key]) for c in combos], dtype=buffers[name].dtype)
        buffers[name].copy_(values.repeat_interleave(runs_per_combo).to(buffers[name].device))
        out[f"sweep_{key}"] = buffers[name].cpu().numpy().copy()
    return out
