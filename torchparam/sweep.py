"""Hyper-parameter grids on the run axis: every combination gets its own block of runs in one process."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from torchparam.checks import hparams_of
from torchparam.errors import ConfigError


def grid(sweep: Mapping[str, Mapping[str, Sequence[Any]]]) -> dict[str, Sequence[Any]]:
    """The ``sweep`` config (``{group: {key: [values]}}``) as one level of ``"group.key"`` keys.

    >>> grid({"agent": {}, "explorer": {"sigma": [5, 19]}})
    {'explorer.sigma': [5, 19]}
    """
    return {f"{group}.{key}": values for group, keys in sweep.items() for key, values in (keys or {}).items()}


def combinations(sweep: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """All combinations of a grid ``{key: [values]}``, in row-major order (the last key varies fastest)."""
    if not sweep:
        return [{}]
    for key, values in sweep.items():
        if not isinstance(values, Sequence) or isinstance(values, str) or len(values) == 0:
            raise ConfigError(f"sweep.{key} must be a non-empty list of values, got {values!r}")
    keys = list(sweep)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(sweep[k] for k in keys))]


def first_values(group: str, target: type, combos: list[dict[str, Any]]) -> dict[str, Any]:
    """The first combination's values of ``group``'s swept hyper-parameters, to build ``target`` with.

    The constructor checks the relations between a module's values (meta's ``sigma_zero`` within
    ``sigma_max``), and the base config's value of a swept key is used by no run: it must not fail
    a grid whose own values are fine. Every combination's values are checked here first, so a bad
    one is named ``sweep.GROUP.NAME``. Keys ``target`` does not declare are left to :func:`apply`.
    """
    declared = getattr(target, "HPARAMS", {})
    keys = [key for key in combos[0] if key.partition(".")[0] == group and key.partition(".")[2] in declared]
    for key in keys:
        for combo in combos:
            declared[key.partition(".")[2]](f"sweep.{key}", combo[key])
    return {key.partition(".")[2]: combos[0][key] for key in keys}


def apply(modules: Mapping[str, nn.Module], combos: list[dict[str, Any]], runs_per_combo: int) -> dict[str, np.ndarray]:
    """Give runs ``[i * runs_per_combo, (i + 1) * runs_per_combo)`` the values of combination i.

    Only the hyper-parameters a module declares (``HPARAMS``, see :mod:`torchparam.checks`) can be
    swept, and every value goes through the same check as in a plain config; the module's
    :meth:`check_hparams` then checks the relations between them, run by run.

    Args:
        modules: ``{"agent": agent, "explorer": explorer}``; keys are ``GROUP.NAME`` where NAME is a
            declared per-run hyper-parameter of that module.
        combos: from :func:`combinations`.
        runs_per_combo: the config's ``runs``.

    Returns:
        ``{"sweep_GROUP.NAME": [R] values}``, to store beside the trajectories.

    Raises:
        ConfigError: naming a key that is not a per-run hyper-parameter, or a value its check refuses.
    """
    out: dict[str, np.ndarray] = {}
    touched: dict[str, nn.Module] = {}
    for key in combos[0]:
        group, _, name = key.partition(".")
        module = modules.get(group)
        if module is None:
            raise ConfigError(f"sweep.{key}: unknown group {group!r}; sweeps set {sorted(modules)} keys")
        declared = hparams_of(module)
        if name not in declared and not declared:
            raise ConfigError(f"sweep.{key}: {type(module).__name__} has no per-run hyper-parameters (its runs share "
                              f"its settings); sweep it with a Hydra multirun instead: -m {key}=A,B")
        if name not in declared:
            raise ConfigError(f"sweep.{key}: not a per-run hyper-parameter; those of {group!r} are {sorted(declared)}")
        check = declared[name]
        values = [check(f"sweep.{key}", c[key]) for c in combos]
        buffer = getattr(module, name)
        column = torch.tensor(values, dtype=buffer.dtype).repeat_interleave(runs_per_combo)
        buffer.copy_(column.to(buffer.device))
        out[f"sweep_{key}"] = buffer.cpu().numpy().copy()
        touched[group] = module
    for module in touched.values():
        try:
            module.check_hparams()  # type: ignore[operator]  # declared by every module with HPARAMS
        except ConfigError as error:
            raise ConfigError(f"sweep: {error}") from None
    return out
