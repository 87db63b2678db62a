"""Hyper-parameters as flat ``key: value`` pairs (for TensorBoard's HParams and for grouping sweep jobs)."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from typing import Any

from torchparam.summary import headline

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


def hparam_metrics(summary: Mapping[str, Any]) -> dict[str, float]:
    """The HParams metric of a run: its headline value (:func:`torchparam.summary.headline`), as Optuna and the CLI.

    Returns:
        ``{"summary/mean_<metric>": value}``, or ``{}`` when the run recorded no step (no value to compare).

    >>> hparam_metrics({"metric": "episode_return", "mean_episode_return": 0.25, "mean_engagement": 9.0})
    {'summary/mean_episode_return': 0.25}
    >>> hparam_metrics({"metric": "engagement", "steps_done": 0})
    {}
    """
    metric, value = headline(summary)
    return {} if math.isnan(value) else {f"summary/mean_{metric}": value}
