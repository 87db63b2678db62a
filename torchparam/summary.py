"""Per-phase and overall statistics of recorded runs, and the one choice of headline metric, from numpy alone."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

#: the metrics a summary leads with, in order of preference: the first one recorded is the headline
HEADLINE = ("engagement", "episode_return", "reward")


def headline_metric(arrays: Mapping[str, Any]) -> str:
    """The headline metric of a run: the first of :data:`HEADLINE` among ``arrays`` (``"reward"`` if none is).

    >>> headline_metric({"reward": 0, "episode_return": 0})
    'episode_return'
    """
    return next((key for key in HEADLINE if key in arrays), HEADLINE[-1])


def headline(summary: Mapping[str, Any]) -> tuple[str, float]:
    """The metric and the single value that stand for a run: the printed line, the Optuna objective, HParams.

    Args:
        summary: the output of :func:`summarize` (or a ``summary.json``).

    Returns:
        ``(metric, mean)``; the mean is NaN when the run recorded no step.

    >>> headline({"metric": "episode_return", "mean_episode_return": -3.5})
    ('episode_return', -3.5)
    >>> headline({"metric": "engagement"})
    ('engagement', nan)
    """
    metric = summary.get("metric", HEADLINE[0])
    return metric, float(summary.get(f"mean_{metric}", math.nan))


def switch_steps(optimal_action: np.ndarray, optimal_param: np.ndarray) -> list[int]:
    """Steps at which the optimal tuple changes.

    >>> switch_steps(np.array([0, 0, 1, 1]), np.array([5.0, 5.0, 5.0, 19.0]))
    [2, 3]
    """
    change = (np.diff(optimal_action) != 0) | (np.diff(optimal_param) != 0)
    return (np.flatnonzero(change) + 1).tolist()


class RunMeans(NamedTuple):
    """Per-run means of one quantity, read from the arrays of either keep mode (see :func:`per_run_means`)."""

    per_run: np.ndarray  # [R] mean over all steps
    per_phase: list[np.ndarray]  # [R] mean over each phase
    phase_mean: list[float]  # mean over all runs and steps of each phase
    finite: int  # number of finite entries (for example episodes that ended)
    phase_count: tuple[int, ...] = ()  # entries behind each phase_mean (to pool jobs, see :func:`pool`)


def per_run_means(arrays: Mapping[str, np.ndarray], key: str, bounds: Sequence[int], nan: bool = False) -> RunMeans:
    """Per-run means of ``key`` over all steps and over each ``[bounds[i], bounds[i + 1])``, in either keep mode.

    With ``metrics.keep=mean`` the ``[1, T]`` array is only the mean run; the per-run numbers come from
    ``key_segment_sum`` and ``key_segment_count`` (``[S * R]``, segment-major) and ``segment_start`` ``[S]``.

    Args:
        arrays: the contents of ``metrics.npz``.
        key: a per-run float scalar quantity.
        bounds: phase boundaries ``[0, ..., steps_done]``.
        nan: ignore NaN entries (episode returns); otherwise a plain mean (``keep="mean"`` always
            ignores them: it keeps sums of finite values).

    >>> arrays = {"reward": np.array([[1.0, 3.0], [2.0, 2.0]])}
    >>> per_run_means(arrays, "reward", [0, 1, 2]).per_run.tolist()
    [2.0, 2.0]
    """
    mean = np.nanmean if nan else np.mean
    if f"{key}_segment_sum" not in arrays:  # every run kept
        values = arrays[key]
        phases = [values[:, a:b] for a, b in zip(bounds[:-1], bounds[1:])]
        return RunMeans(mean(values, axis=1), [mean(p, axis=1) for p in phases], [float(mean(p)) for p in phases],
                        int(np.isfinite(values).sum()),
                        tuple(int(np.isfinite(p).sum() if nan else p.size) for p in phases))
    starts = arrays["segment_start"]
    sums = arrays[f"{key}_segment_sum"].reshape(len(starts), -1)
    counts = arrays[f"{key}_segment_count"].reshape(len(starts), -1)
    with np.errstate(invalid="ignore", divide="ignore"):
        per_phase, overall, phase_count = [], [], []
        for a, b in zip(bounds[:-1], bounds[1:]):
            inside = (starts >= a) & (starts < b)
            s, c = sums[inside].sum(0), counts[inside].sum(0)
            per_phase.append(s / c)
            overall.append(float(s.sum() / c.sum()) if c.sum() else math.nan)
            phase_count.append(int(c.sum()))
        return RunMeans(sums.sum(0) / counts.sum(0), per_phase, overall, int(counts.sum()), tuple(phase_count))


def run_count(arrays: Mapping[str, np.ndarray], key: str) -> int:
    """R, read from the arrays of either keep mode (the ``[1, T]`` mean run of ``keep="mean"`` is not one run).

    >>> run_count({"segment_start": np.array([0, 50]), "reward_segment_sum": np.zeros(6),
    ...            "reward": np.zeros((1, 100))}, "reward")
    3
    """
    if f"{key}_segment_sum" in arrays:
        return len(arrays[f"{key}_segment_sum"]) // max(len(arrays["segment_start"]), 1)
    return int(arrays[key].shape[0])


def phase_bounds(arrays: Mapping[str, np.ndarray], steps_done: int) -> list[int]:
    """``[0, switch steps..., steps_done]``: the phases of the schedule (one phase without ``optimal_action``)."""
    if "optimal_action" in arrays:
        return [0, *switch_steps(arrays["optimal_action"], arrays["optimal_param"]), steps_done]
    return [0, steps_done]


def pool(parts: Sequence[RunMeans]) -> RunMeans:
    """The runs of several jobs (with the same phases) as one population: per-run means joined, phase means weighted.

    >>> a = per_run_means({"reward": np.array([[1.0, 3.0]])}, "reward", [0, 2])
    >>> b = per_run_means({"reward": np.array([[2.0, 2.0], [4.0, 4.0]])}, "reward", [0, 2])
    >>> joined = pool([a, b])
    >>> joined.per_run.tolist(), joined.phase_mean
    ([2.0, 2.0, 4.0], [2.6666666666666665])
    """
    if len(parts) == 1:
        return parts[0]
    counts = np.array([part.phase_count for part in parts], dtype=np.float64)  # [jobs, phases]
    means = np.array([part.phase_mean for part in parts], dtype=np.float64)
    with np.errstate(invalid="ignore"):
        weighted = (np.where(counts > 0, means, 0.0) * counts).sum(0) / counts.sum(0)
    return RunMeans(np.concatenate([part.per_run for part in parts]),
                    [np.concatenate(phase) for phase in zip(*(part.per_phase for part in parts))],
                    [float(w) for w in weighted], sum(part.finite for part in parts),
                    tuple(int(c) for c in counts.sum(0)))


def ignores_nan(key: str) -> bool:
    """Whether ``key``'s NaN entries are gaps, not failures: episode returns are NaN between episode ends."""
    return key == "episode_return"


def headline_means(arrays: Mapping[str, np.ndarray], steps_done: int) -> tuple[str, list[int], RunMeans]:
    """The headline metric, the phase bounds and the per-run means of a run's arrays (either keep mode).

    Runs without a finished episode stay NaN without a warning.
    """
    key = headline_metric(arrays)
    bounds = phase_bounds(arrays, steps_done)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return key, bounds, per_run_means(arrays, key, bounds, nan=ignores_nan(key))


def mean_sd(per_run: np.ndarray) -> tuple[float, float]:
    """The mean of per-run means and their sd over runs (numpy's, ddof=0), NaN runs left out.

    >>> mean_sd(np.array([1.0, 3.0, np.nan]))
    (2.0, 1.0)
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.nanmean(per_run)), float(np.nanstd(per_run))


def phase_rows(means: RunMeans, bounds: Sequence[int], optimal_action: np.ndarray,
               optimal_param: np.ndarray) -> list[dict[str, Any]]:
    """One row per schedule phase: its span, optimal tuple, mean over runs and steps, and sd of the per-run means.

    Returns:
        ``[{"start", "stop", "action", "param", "mean", "sd_over_runs"}, ...]``.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return [{"start": a, "stop": b, "action": f"a{int(optimal_action[a]) + 1}", "param": float(optimal_param[a]),
                 "mean": mean, "sd_over_runs": float(phase.std())}
                for a, b, phase, mean in zip(bounds[:-1], bounds[1:], means.per_phase, means.phase_mean)]


def summarize(arrays: Mapping[str, np.ndarray], steps_done: int, runs: int) -> dict[str, Any]:
    """Headline numbers: mean of the headline metric per schedule phase and overall, with sd over runs.

    This is ``summary.json`` without ``"status"``, ``"config"`` and ``"code"`` (the app adds those). Episodic tasks
    (``episode_return`` recorded) report the mean return of the episodes that ended; multi-context
    tasks (``context`` recorded, every run kept) add the mean per context; runs of a run-axis sweep
    (``sweep_*`` recorded) are grouped by their values. The sd is numpy's (ddof=0) over per-run means.

    Args:
        arrays: the contents of ``metrics.npz`` (either keep mode).
        steps_done: the steps recorded.
        runs: the configured number of runs, reported when no step was recorded.

    Returns:
        ``{"runs", "steps_done", "metric", "mean_<metric>", "sd_<metric>_over_runs", ...}``.

    >>> summarize({"reward": np.array([[1.0, 3.0], [2.0, 4.0]])}, steps_done=2, runs=2)
    {'runs': 2, 'steps_done': 2, 'metric': 'reward', 'mean_reward': 2.5, 'sd_reward_over_runs': 0.5}
    """
    key = headline_metric(arrays)
    if steps_done == 0 or key not in arrays:  # failed before the first step was recorded
        return {"runs": int(runs), "steps_done": steps_done, "metric": key}
    values = arrays[key]  # [R, T], or [1, T] (the mean over runs) with metrics.keep=mean
    out: dict[str, Any] = {"runs": run_count(arrays, key), "steps_done": steps_done, "metric": key}
    key, bounds, means = headline_means(arrays, steps_done)
    per_run = means.per_run
    out[f"mean_{key}"], out[f"sd_{key}_over_runs"] = mean_sd(per_run)
    if key == "episode_return":
        with warnings.catch_warnings():  # no episode ended in the last tenth: NaN, quietly
            warnings.simplefilter("ignore", RuntimeWarning)
            last = values[:, -max(steps_done // 10, 1):]
            out["episodes"] = means.finite
            out["mean_episode_return_last_tenth"] = float(np.nanmean(last))
        lengths = arrays.get("episode_length")
        if lengths is not None and (lengths > 0).any():
            out["mean_episode_length"] = float(lengths[lengths > 0].mean())
    if "context" in arrays and "segment_start" not in arrays:  # per-run contexts (not kept by metrics.keep=mean)
        contexts = arrays["context"]
        out["contexts"] = [
            {"context": int(c), "steps": int((contexts == c).sum()), f"mean_{key}": float(values[contexts == c].mean()),
             f"sd_{key}_over_runs": float(np.std([values[r][contexts[r] == c].mean() for r in range(len(values))
                                                  if (contexts[r] == c).any()]))}
            for c in np.unique(contexts)
        ]
    if "optimal_action" in arrays:
        rename = {"mean": f"mean_{key}", "sd_over_runs": f"sd_{key}_over_runs"}
        out["phases"] = [{rename.get(k, k): v for k, v in row.items()}
                         for row in phase_rows(means, bounds, arrays["optimal_action"], arrays["optimal_param"])]
    sweep_keys = [k for k in arrays if k.startswith("sweep_")]
    if sweep_keys:
        table = np.stack([arrays[k] for k in sweep_keys], 1)
        combos, index = np.unique(table, axis=0, return_inverse=True)
        rows = [{"values": {k[len("sweep_"):]: float(f"{v:.7g}") for k, v in zip(sweep_keys, combo)},
                 "runs": int((index == i).sum()), f"mean_{key}": float(per_run[index == i].mean()),
                 f"sd_{key}_over_runs": float(per_run[index == i].std())} for i, combo in enumerate(combos)]
        out["sweep"] = sorted(rows, key=lambda row: -row[f"mean_{key}"])
    return out
