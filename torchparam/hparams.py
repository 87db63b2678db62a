"""Hyper-parameters as flat ``key: value`` pairs (for TensorBoard's HParams and for grouping sweep jobs)."""

from __future__ import annotations

import json
from typing import Any, Iterable, Mapping

#: the config keys that describe a model and its task (the rest of the top level is bookkeeping)
MODEL_GROUPS = ("env", "agent", "explorer")
#: top-level keys logged beside the groups
RUN_KEYS = ("seed", "runs", "steps")


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings as one level of dotted keys; lists and other leaves stay as they are.

    >>> flatten({"explorer": {"sigma": 19.0, "beta": 4.0}, "seed": 0})
    {'explorer.sigma': 19.0, 'explorer.beta': 4.0, 'seed': 0}
    """
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, prefix=f"{name}."))
        else:
            out[name] = value
    return out


def scalar(value: Any) -> bool | int | float | str:
    """A value TensorBoard's HParams accepts: numbers, booleans and strings as they are, anything else as JSON."""
    if isinstance(value, (bool, int, float, str)):
        return value
    return json.dumps(value, separators=(",", ":"), default=str)


def run_hparams(config: Mapping[str, Any], groups: Iterable[str] = MODEL_GROUPS,
                keys: Iterable[str] = RUN_KEYS) -> dict[str, bool | int | float | str]:
    """The hyper-parameters of a run: every leaf of ``env.*``, ``agent.*``, ``explorer.*``, and seed, runs, steps.

    Args:
        config: the resolved config as plain Python (``torchparam.config.to_container(cfg)``).
        groups: the config groups to flatten.
        keys: the top-level keys to add.

    Returns:
        ``{"explorer.sigma": 19.0, ..., "seed": 0}`` with values TensorBoard can log.
    """
    flat = flatten({group: config[group] for group in groups if group in config})
    flat.update({key: config[key] for key in keys if key in config})
    return {key: scalar(value) for key, value in flat.items()}
