"""``python -m torchparam.report DIR [DIR ...]``: one table, plot and JSON over run and sweep directories.

Every job found under the DIRs (a folder holding ``.hydra/config.yaml``, or a ``summary.json``) is read;
jobs that describe the same model (the same ``env``, ``agent`` and ``explorer`` config and the same
number of steps; seeds and ``runs`` may differ) are one population: their runs are concatenated along
the run axis, so 4 jobs of ``runs=250`` with different seeds are one model of 1000 runs. Each model
gets one line in ``report.png`` (mean +- sd over runs, Figure-2 style), one row in ``report.md``
(the mean of its headline metric per schedule phase and overall, with the sd over runs and the
number of runs) and an entry in ``report.json``. The statistics and the headline metric (engagement,
else the episode return, else the reward) are those of each run's ``summary.json``
(:mod:`torchparam.summary`); tasks with different metrics get a table and a figure each.
``metrics.keep=mean`` jobs count and spread their runs from the per-run segment sums. Failed jobs
are named with their reason and never stop the report.

Examples:
    python -m torchparam.run -m explorer=fixed,meta,kalman seed=0,1 hydra.sweep.dir=multirun/fig2
    python -m torchparam.report multirun/fig2                  # writes multirun/fig2/report/
    python -m torchparam.report multirun/tune --sort mean      # an Optuna study, best trial first
    python -m torchparam.report multirun/a multirun/b --label explorer.sigma --out cmp/
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from torchparam import plots
from torchparam.hparams import MODEL_GROUPS, flatten
from torchparam.summary import (
    HEADLINE,
    RunMeans,
    headline_means,
    headline_metric,
    ignores_nan,
    mean_sd,
    phase_bounds,
    phase_rows,
    pool,
    run_count,
)

#: overrides that never distinguish models: the run axis and bookkeeping
POPULATION_KEYS = ("seed", "runs")
#: metrics.npz arrays ``[R]`` of a grid swept on the run axis (``sweep.explorer.sigma=[...]``)
GRID_PREFIX = "sweep_"
#: the metrics.npz arrays the report reads (besides ``sweep_*``): headline metrics, their segment sums, the schedule
READ_KEYS = (*HEADLINE, *(f"{key}_segment_{kind}" for key in HEADLINE for kind in ("sum", "count")),
             "segment_start", "optimal_action", "optimal_param")
BOOKKEEPING_KEYS = ("progress", "flush_every", "figure", "device", "checkpoint", "checkpoint_every", "resume",
                    "check_finite")


class ReportError(Exception):
    """Nothing to report: the message names the directory and what was expected there."""


@dataclass
class Job:
    """One job (one process, R runs) found under a report's input directories."""

    name: str
    path: Path
    config: dict[str, Any]
    overrides: list[str]
    choices: dict[str, Any]
    summary: dict[str, Any]
    reason: str | None = None          # why the job is not in the report (failed, or unreadable)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    #: whether ``arrays[metric]`` holds this job's own runs: False for the grid points of a keep=mean job,
    #: whose ``[1, T]`` mean is over all its points
    own_curve: bool = True

    @property
    def ok(self) -> bool:
        return self.reason is None

    @property
    def metric(self) -> str:
        return headline_metric(self.arrays)

    @property
    def steps(self) -> int:
        return int(self.arrays[self.metric].shape[1])

    @property
    def runs(self) -> int:
        return run_count(self.arrays, self.metric)

    @property
    def keep_mean(self) -> bool:
        """A ``metrics.keep=mean`` job: ``arrays[metric]`` is the ``[1, T]`` mean over runs."""
        return f"{self.metric}_segment_sum" in self.arrays


@dataclass
class Model:
    """Jobs that ran the same model, their runs pooled along the run axis."""

    label: str
    jobs: list[Job]
    metric: str
    steps: int
    means: RunMeans                    # the pooled per-run means (as each job's summary.json computes them)
    bounds: list[int]                  # the schedule's phases [0, ..., T]
    curve: np.ndarray | None           # [R, T] to draw, [1, T] (a mean over runs only), or None (cannot draw)
    optimal_action: np.ndarray | None  # [T]
    optimal_param: np.ndarray | None   # [T]

    @property
    def runs(self) -> int:
        return int(len(self.means.per_run))

    @property
    def mean(self) -> float:
        return mean_sd(self.means.per_run)[0]

    def greedy(self, key: str, policy: str = "final") -> np.ndarray | None:
        """The pooled per-run ``final_greedy_*`` of summary.json (``key``: return or success; ``policy="best"``:
        ``best_greedy_*``, the kept policies of ``evaluate.keep_best``); None unless every job has them."""
        values = [job.summary.get(f"{policy}_greedy_{key}_per_run") for job in self.jobs]
        if not values or any(v is None for v in values):
            return None
        return np.concatenate([np.asarray(v, dtype=np.float64) for v in values])

    @property
    def rank_value(self) -> float:
        """What ranks the model: its final greedy return where every job played one (deep benchmarks: the
        training return mixes in the exploration), else its headline mean."""
        greedy = self.greedy("return")
        return self.mean if greedy is None else mean_sd(greedy)[0]

    def stats(self) -> dict[str, Any]:
        """Mean over runs, overall and per schedule phase, with the sd over runs of the per-run means."""
        mean, sd = mean_sd(self.means.per_run)
        out: dict[str, Any] = {
            "label": self.label, "metric": self.metric, "runs": self.runs, "steps": self.steps,
            "jobs": [job.name for job in self.jobs], "seeds": [job.config.get("seed") for job in self.jobs],
            "mean": mean, "sd_over_runs": sd, "phases": [],
        }
        for policy in ("final", "best"):
            for key in ("return", "success"):
                greedy = self.greedy(key, policy)
                if greedy is not None:
                    out[f"{policy}_greedy_{key}"], out[f"{policy}_greedy_{key}_sd_over_runs"] = mean_sd(greedy)
        if self.optimal_action is not None and self.optimal_param is not None:
            out["phases"] = phase_rows(self.means, self.bounds, self.optimal_action, self.optimal_param)
        return out


# ---------------------------------------------------------------- finding and reading jobs

def _natural(path: Path) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(path))]


def is_job_dir(path: Path) -> bool:
    return (path / ".hydra" / "config.yaml").is_file() or (path / "summary.json").is_file()


def find_job_dirs(root: Path, skip: Sequence[Path] = ()) -> list[Path]:
    """Job folders at or under ``root`` (not descending into a job, nor into hidden folders such as ``.submitit``)."""
    skip_set = {p.resolve() for p in skip}
    found: list[Path] = []
    for here, dirs, _files in os.walk(root):
        path = Path(here)
        if path.resolve() in skip_set:
            dirs[:] = []
            continue
        if is_job_dir(path):
            found.append(path)
            dirs[:] = []
            continue
        dirs[:] = [d for d in dirs if not d.startswith(".")]
    return sorted(found, key=_natural)


def _load_yaml(path: Path) -> Any:
    # Hydra's own files: plain YAML (interpolations stay strings; no resolver is needed to read them)
    with open(path) as f:
        return yaml.safe_load(f)


def _first_line(path: Path) -> str:
    for line in path.read_text(errors="replace").splitlines():
        if line.strip():
            return line.strip()
    return f"{path.name} is empty"


def read_job(path: Path, name: str) -> Job:
    """Read one job folder; a failed or unreadable job comes back with ``reason`` set, never raising."""
    hydra_dir = path / ".hydra"
    config: dict[str, Any] = {}
    overrides: list[str] = []
    choices: dict[str, Any] = {}
    summary: dict[str, Any] = {}
    reason: str | None = None
    try:
        if (path / "summary.json").is_file():
            summary = json.loads((path / "summary.json").read_text())
        if (hydra_dir / "config.yaml").is_file():
            config = _load_yaml(hydra_dir / "config.yaml") or {}
            if (hydra_dir / "overrides.yaml").is_file():
                overrides = [str(o) for o in (_load_yaml(hydra_dir / "overrides.yaml") or [])]
            if (hydra_dir / "hydra.yaml").is_file():
                hydra_cfg = _load_yaml(hydra_dir / "hydra.yaml") or {}
                choices = dict(((hydra_cfg.get("hydra") or {}).get("runtime") or {}).get("choices") or {})
        else:
            config = dict(summary.get("config") or {})
    except (OSError, ValueError, yaml.YAMLError) as error:
        reason = f"unreadable: {type(error).__name__}: {error}"
    job = Job(name, path, config, overrides, choices, summary, reason)
    if job.reason is not None:
        return job
    status = summary.get("status", "ok")
    if (path / "error.txt").is_file():
        job.reason = _first_line(path / "error.txt")
    elif status != "ok":
        done = f" at step {summary['steps_done']}" if "steps_done" in summary else ""
        job.reason = f'summary.json has "status": "{status}"{done}'
    elif not (path / "metrics.npz").is_file():
        job.reason = "no metrics.npz"
    else:
        try:
            with np.load(path / "metrics.npz") as data:
                job.arrays = {k: data[k] for k in data.files if k in READ_KEYS or k.startswith(GRID_PREFIX)}
        except (OSError, ValueError) as error:
            job.reason = f"metrics.npz unreadable: {type(error).__name__}: {error}"
            return job
        job.reason = _arrays_problem(job)
    return job


def _arrays_problem(job: Job) -> str | None:
    """Why the job's arrays cannot be reported (None when they can)."""
    if not any(key in job.arrays for key in HEADLINE):
        return f"metrics.npz has none of {', '.join(map(repr, HEADLINE))}"
    metric = job.metric
    if job.arrays[metric].ndim != 2 or job.steps == 0:
        return f"metrics.npz '{metric}' is not [R, T] with T > 0, got shape {list(job.arrays[metric].shape)}"
    metrics_config = job.config.get("metrics")
    if isinstance(metrics_config, dict) and metrics_config.get("keep") == "mean" and not job.keep_mean:
        return (f"metrics.keep=mean, but metrics.npz has no '{metric}_segment_sum': its [1, T] '{metric}' is a mean "
                f"over runs, so the number of runs and the sd over runs cannot be read")
    if job.keep_mean:
        starts = job.arrays.get("segment_start")
        sums, counts = job.arrays[f"{metric}_segment_sum"], job.arrays.get(f"{metric}_segment_count")
        if starts is None or counts is None or len(starts) == 0 or sums.shape != counts.shape \
                or sums.ndim != 1 or len(sums) % len(starts):
            return (f"metrics.npz '{metric}_segment_sum' {list(sums.shape)} does not match '{metric}_segment_count' "
                    f"and 'segment_start' (expected [S * R], [S * R] and [S])")
    try:
        headline_means(job.arrays, job.steps)
    except (ValueError, IndexError, KeyError) as error:
        return f"metrics.npz '{metric}' unreadable: {type(error).__name__}: {error}"
    return None


def _select_runs(job: Job, mask: np.ndarray) -> dict[str, np.ndarray]:
    """The job's arrays of the runs in ``mask`` (``[R]``), in either keep mode; ``sweep_*`` arrays left out."""
    arrays = {k: v for k, v in job.arrays.items() if not k.startswith(GRID_PREFIX)}
    metric = job.metric
    if not job.keep_mean:
        arrays[metric] = job.arrays[metric][mask]
        return arrays
    segments = len(job.arrays["segment_start"])
    for kind in ("sum", "count"):
        name = f"{metric}_segment_{kind}"
        arrays[name] = job.arrays[name].reshape(segments, -1)[:, mask].ravel()
    return arrays


def split_grid(job: Job) -> list[Job]:
    """A job that swept a grid on its run axis (``sweep_GROUP.NAME`` arrays ``[R]``) as one part per grid point.

    Each part keeps that point's runs, its config holds the point's values, and ``GROUP.NAME=VALUE``
    joins its overrides, so parts group and label like jobs of a Hydra sweep over those keys.
    """
    keys = sorted(k for k in job.arrays if k.startswith(GRID_PREFIX))
    runs = job.runs
    if not keys:
        return [job]
    wrong = [f"'{k}' {list(job.arrays[k].shape)}" for k in keys if job.arrays[k].shape != (runs,)]
    if wrong:  # the grid points cannot be told apart: refuse rather than merge them into one model
        job.reason = (f"run-axis sweep arrays {', '.join(wrong)} are not one value per run [{runs}]: "
                      f"its grid points cannot be told apart")
        return [job]
    table = np.stack([job.arrays[k] for k in keys], axis=1)
    _, first = np.unique(table, axis=0, return_index=True)
    parts = []
    for row in table[np.sort(first)]:
        mask = (table == row).all(axis=1)
        values = {k[len(GRID_PREFIX):]: float(f"{v:.7g}") for k, v in zip(keys, row)}
        config = json.loads(json.dumps(job.config, default=str))
        for key, value in values.items():
            group, _, name = key.partition(".")
            config.setdefault(group, {})[name] = value
        point = ",".join(f"{k}={v:g}" for k, v in values.items())
        parts.append(Job(f"{job.name}[{point}]", job.path, config,
                         [*job.overrides, *(f"{k}={v:g}" for k, v in values.items())], job.choices, job.summary,
                         None, _select_runs(job, mask), own_curve=not job.keep_mean or bool(mask.all())))
    return parts


def read_jobs(roots: Sequence[Path], skip: Sequence[Path] = ()) -> list[Job]:
    """Every job under ``roots``, named by its path relative to its root (prefixed by the root when several)."""
    jobs: list[Job] = []
    for root in roots:
        dirs = find_job_dirs(root, skip)
        if not dirs:
            raise ReportError(f"no job directories under {root} (expected a run directory holding "
                              f".hydra/config.yaml or summary.json, or a multirun directory of them)")
        for path in dirs:
            rel = path.relative_to(root).as_posix()
            name = root.name if rel == "." else rel
            if len(roots) > 1 and rel != ".":
                name = f"{root.name}/{rel}"
            job = read_job(path, name)
            jobs.extend(split_grid(job) if job.ok else [job])
    return jobs


# ---------------------------------------------------------------- grouping jobs into models

def _override_key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def _explorer_name(job: Job) -> str:
    choice = job.choices.get("explorer")
    if choice:
        return str(choice)
    target = str((job.config.get("explorer") or {}).get("_target_", "model"))
    return target.rsplit(".", 1)[-1]


def _identity(job: Job) -> str:
    """What makes a model: its env, agent and explorer configs and its number of steps (not seed, runs, logging)."""
    model = {group: job.config.get(group) for group in MODEL_GROUPS}
    return json.dumps({"model": model, "steps": job.steps}, sort_keys=True, default=str)


def _lookup(job: Job, key: str) -> Any:
    if key in job.choices and not isinstance(job.choices[key], dict):
        return job.choices[key]
    node: Any = job.config
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (dict, list)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def group_jobs(jobs: Sequence[Job], label_keys: Sequence[str] = ()) -> tuple[dict[str, list[Job]], list[Job]]:
    """Group readable jobs into models.

    Args:
        jobs: readable jobs (``job.ok``), in report order.
        label_keys: config keys (``explorer.sigma``) or group names (``explorer``) whose values define a model;
            empty: jobs with the same env, agent and explorer configs and steps are one model, labelled by the
            explorer and the overrides that differ between jobs (other than seed and runs).

    Returns:
        ``{label: jobs}`` in order of first appearance, and the jobs left out because their number of steps
        differs from the other jobs of their model (their ``reason`` says so).

    Raises:
        ReportError: a label key that no job's config has.
    """
    if label_keys:
        for key in label_keys:
            if all(_lookup(job, key) is None for job in jobs):
                raise ReportError(f"--label {key}: no job's config has this key (try e.g. explorer, "
                                  f"explorer.sigma, seed; keys of the first job: "
                                  f"{', '.join(sorted(flatten(jobs[0].config))[:12])}, ...)")
        keyed = {id(job): " ".join(f"{key}={_fmt(_lookup(job, key))}" for key in label_keys) for job in jobs}
    else:
        keyed = _default_labels(jobs)
    groups: dict[str, list[Job]] = {}
    for job in jobs:
        groups.setdefault(keyed[id(job)], []).append(job)
    for label, members in list(groups.items()):  # one metric per model (--label may join different tasks)
        for job in [j for j in members if j.metric != members[0].metric]:
            members.remove(job)
            groups.setdefault(f"{label} ({job.metric})", []).append(job)
    left_out: list[Job] = []
    for label, members in groups.items():
        head = members[0]
        for job in [j for j in members if j.steps != head.steps]:
            job.reason = f"T={job.steps} steps, but the model '{label}' has T={head.steps} (job {head.name})"
            members.remove(job)
            left_out.append(job)
        bounds = phase_bounds(head.arrays, head.steps)
        for job in [j for j in members if phase_bounds(j.arrays, j.steps) != bounds]:
            job.reason = (f"its schedule switches at steps {phase_bounds(job.arrays, job.steps)[1:-1]}, but the "
                          f"model '{label}' at {bounds[1:-1]} (job {head.name})")
            members.remove(job)
            left_out.append(job)
    return groups, left_out


def _short(override: str) -> str:
    """``explorer.sigma=18.065901239245008`` -> ``explorer.sigma=18.07`` (Optuna's trial values, for labels)."""
    key, sep, value = override.partition("=")
    try:
        return f"{key}={float(value):.4g}" if sep and not value.isdigit() else override
    except ValueError:
        return override


def _default_labels(jobs: Sequence[Job]) -> dict[int, str]:
    identities = {id(job): _identity(job) for job in jobs}
    relevant = [[o for o in job.overrides
                 if _override_key(o) not in (*POPULATION_KEYS, *BOOKKEEPING_KEYS, "explorer")
                 and not _override_key(o).startswith(("hydra", "metrics."))] for job in jobs]
    shared = set.intersection(*(set(r) for r in relevant)) if relevant else set()
    first: dict[str, Job] = {}
    labels: dict[str, str] = {}
    for job, overrides in zip(jobs, relevant):
        ident = identities[id(job)]
        if ident in labels:
            continue
        first[ident] = job
        varying = [_short(o) for o in overrides if o not in shared]
        labels[ident] = " ".join([_explorer_name(job), *varying])
    # two models with one label (configs that differ without differing overrides): name the differing keys
    by_label: dict[str, list[str]] = {}
    for ident, label in labels.items():
        by_label.setdefault(label, []).append(ident)
    for label, idents in by_label.items():
        if len(idents) < 2:
            continue
        flats = [flatten({g: first[i].config.get(g) for g in MODEL_GROUPS}) for i in idents]
        differing = sorted(k for k in set().union(*flats) if len({_fmt(f.get(k)) for f in flats}) > 1)
        for n, (ident, flat) in enumerate(zip(idents, flats)):
            extra = " ".join(f"{k}={_fmt(flat.get(k))}" for k in differing[:3])
            labels[ident] = f"{label} {extra}".strip() if extra else f"{label} #{n + 1}"
    return {id(job): labels[identities[id(job)]] for job in jobs}


def _latest(values: np.ndarray) -> np.ndarray:
    """Each row's last finite value up to each step (NaN before the first): episode returns as a curve.

    >>> _latest(np.array([[np.nan, 1.0, np.nan, 3.0, np.nan]]))
    array([[nan,  1.,  1.,  3.,  3.]])
    """
    index = np.where(np.isfinite(values), np.arange(values.shape[1]), 0)
    index = np.maximum.accumulate(index, axis=1)
    out = np.take_along_axis(values, index, axis=1)
    return np.where(np.isfinite(values).cumsum(1) > 0, out, np.nan)


def _curve(members: Sequence[Job]) -> np.ndarray | None:
    """What ``report.png`` draws: every run ``[R, T]``; with keep=mean jobs the run-weighted mean ``[1, T]`` only.

    Episode returns (NaN between episode ends) are drawn as the return of each run's latest episode.
    """
    metric = members[0].metric
    drawn = [job for job in members if job.own_curve]
    if not drawn:
        return None
    values = [job.arrays[metric].astype(np.float64) for job in drawn]
    if ignores_nan(metric):
        values = [_latest(v) for v in values]
    if not any(job.keep_mean for job in drawn):
        return np.concatenate(values, axis=0)
    with warnings.catch_warnings():  # steps at which no episode of a job ended
        warnings.simplefilter("ignore", RuntimeWarning)
        means = np.stack([np.nanmean(v, axis=0) for v in values])
    weights = np.array([job.runs for job in drawn], dtype=np.float64)[:, None] * np.isfinite(means)
    with np.errstate(invalid="ignore"):
        return ((np.where(np.isfinite(means), means, 0.0) * weights).sum(0) / weights.sum(0))[None]


def build_models(groups: dict[str, list[Job]]) -> tuple[list[Model], list[str]]:
    """One model per group, its runs pooled; and notes on what keep=mean jobs leave out of the figure."""
    models, notes = [], []
    for label, members in groups.items():
        if not members:
            continue
        head = members[0]
        metric, bounds, _ = headline_means(head.arrays, head.steps)
        means = pool([headline_means(job.arrays, job.steps)[2] for job in members])
        curve = _curve(members)
        models.append(Model(label, members, metric, head.steps, means, bounds, curve,
                            head.arrays.get("optimal_action"), head.arrays.get("optimal_param")))
        mean_jobs = [job for job in members if job.keep_mean]
        split = [job for job in mean_jobs if not job.own_curve]
        if curve is None:
            notes.append(f"model '{label}': its jobs ({', '.join(j.name for j in split)}) are grid points of "
                         f"metrics.keep=mean run-axis sweeps, whose per-step mean is over all their points: the "
                         f"table's numbers are this point's (from per-run segment sums); report.png does not draw it")
        elif mean_jobs:
            left = f"; not drawn: {', '.join(j.name for j in split)} (its per-step mean is over all grid points)" \
                if split else ""
            notes.append(f"model '{label}': {sum(j.runs for j in mean_jobs)} of its {models[-1].runs} runs come "
                         f"from metrics.keep=mean jobs ({', '.join(j.name for j in mean_jobs)}): the table counts "
                         f"and spreads them from per-run segment sums; report.png draws the mean over runs "
                         f"without the sd band{left}")
    return models, notes


# ---------------------------------------------------------------- writing the report

def _rank(mean: float) -> float:
    return math.inf if math.isnan(mean) else -mean


def _cell(mean: float, sd: float) -> str:
    return "n/a" if math.isnan(mean) else f"{mean:.3f} ± {sd:.3f}"


def _phase_name(phase: dict[str, Any]) -> str:
    return f"{phase['action']} {phase['param']:g} [{phase['start']}, {phase['stop']})"


def _duplicate_seeds(model: Model) -> list[str]:
    notes = []
    seen: dict[Any, Job] = {}
    for job in model.jobs:
        key = (job.config.get("seed"), job.config.get("runs"))
        if key[0] is not None and key in seen and seen[key].path != job.path:  # (parts of one job: other runs)
            notes.append(f"model '{model.label}': jobs {seen[key].name} and {job.name} have the same seed {key[0]} "
                         f"and runs: their runs are copies, not independent samples")
        seen.setdefault(key, job)
    return notes


def _by_metric(items: Sequence[Any], metric_of: Any) -> dict[str, list[Any]]:
    """Items grouped by metric, in order of first appearance: each metric gets its own table and figure."""
    out: dict[str, list[Any]] = {}
    for item in items:
        out.setdefault(metric_of(item), []).append(item)
    return out


def _what(metric: str) -> str:
    if metric == "episode_return":
        return "Mean episode return of the episodes that ended"
    return f"Mean {metric} over runs and steps"


def markdown(stats: list[dict[str, Any]], failed: list[Job], notes: list[str], sources: Sequence[Path],
             optuna: list[dict[str, Any]], figures: dict[str, dict[str, Any]]) -> str:
    """``report.md``: one table per headline metric (its column named by it), the failed jobs and the notes.

    Args:
        figures: per metric, ``{"file": "report.png", "drawn": n, "models": m}`` (absent: no figure).
    """
    lines = ["# torchparam report", "", "Sources: " + ", ".join(f"`{s}`" for s in sources), ""]
    tables = _by_metric(stats, lambda s: s["metric"])
    for metric, rows in tables.items():
        if len(tables) > 1:
            lines += [f"## {metric}", ""]
        lines += [f"{_what(metric)}, ± the sd over runs of each run's mean; runs = R summed over the model's jobs.",
                  ""]
        phase_lists = [[_phase_name(p) for p in s["phases"]] for s in rows]
        same_phases = all(p == phase_lists[0] for p in phase_lists) and bool(phase_lists[0])
        header = ["model", "runs", "jobs", f"mean {metric}"]
        greedy = [f"{policy}_greedy_{key}" for policy in ("final", "best") for key in ("return", "success")
                  if any(f"{policy}_greedy_{key}" in s for s in rows)]
        header += [key.replace("_", " ") for key in greedy]
        if greedy:
            lines += ["Final greedy: the greedy episodes each run played at the end (summary.json), mean ± sd "
                      "over runs; `--sort mean` ranks by the final greedy return where every job has one."
                      + (" Best greedy: the same episodes played by each run's policy at its best curve point "
                         "(evaluate.keep_best)." if any(k.startswith("best") for k in greedy) else ""), ""]
        if same_phases:
            header += phase_lists[0]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for s in rows:
            row = [s["label"].replace("|", "\\|"), str(s["runs"]), str(len(s["jobs"])),
                   _cell(s["mean"], s["sd_over_runs"])]
            row += [_cell(s.get(key, math.nan), s.get(f"{key}_sd_over_runs", math.nan)) for key in greedy]
            if same_phases:
                row += [_cell(p["mean"], p["sd_over_runs"]) for p in s["phases"]]
            lines.append("| " + " | ".join(row) + " |")
        if not same_phases and any(s["phases"] for s in rows):
            lines += ["", "Per phase:", "", f"| model | phase | mean {metric} |", "|---|---|---|"]
            for s in rows:
                lines += [f"| {s['label']} | {_phase_name(p)} | {_cell(p['mean'], p['sd_over_runs'])} |"
                          for p in s["phases"]]
        lines += ["", "Jobs per model:", ""]
        lines += [f"- {s['label']}: {', '.join(s['jobs'])} (seeds {', '.join(map(str, s['seeds']))})" for s in rows]
        figure = figures.get(metric)
        if figure:
            shown = "" if figure["drawn"] == figure["models"] else \
                f" (the {figure['drawn']} best of {figure['models']} models)"
            lines += ["", f"![{metric}]({figure['file']}){shown}"]
        lines.append("")
    for study in optuna:
        lines += [f"Optuna ({study['source']}): best value {study.get('best_value')}, "
                  f"best params {study.get('best_params')}", ""]
    lines += [f"## Failed jobs ({len(failed)})", ""]
    lines += [f"- `{job.name}`: {job.reason}" for job in failed] or ["none"]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def _figure(models: Sequence[Model], plot_max: int, path: Path) -> dict[str, Any] | None:
    """Draw the best ``plot_max`` of ``models`` (all of one metric) that have a curve; None if none has."""
    drawable = [m for m in models if m.curve is not None]
    if not drawable:
        return None
    best_first = (sorted(drawable, key=lambda m: _rank(m.rank_value))[:plot_max] if len(drawable) > plot_max
                  else drawable)
    shown = {m.label for m in best_first}
    drawn = [m for m in drawable if m.label in shown]
    curves = {m.label: m.curve for m in drawn if m.curve is not None}
    head = drawn[0]
    switches = [] if head.optimal_action is None or head.optimal_param is None else \
        plots.switch_steps(head.optimal_action, head.optimal_param)
    with warnings.catch_warnings():  # steps before a model's first episode ended
        warnings.simplefilter("ignore", RuntimeWarning)
        fig = plots.comparison_figure(curves, switches, ylabel=head.metric)
    ax = fig.axes[0]
    # a [1, T] mean over keep=mean runs is not one run: say how many it averages
    relabel = {f"{m.label} (n={len(curves[m.label])})": f"{m.label} (n={m.runs}, mean only)"
               for m in drawn if len(curves[m.label]) != m.runs}
    for line in ax.get_lines():
        if line.get_label() in relabel:
            line.set_label(relabel[line.get_label()])
    more = "" if len(drawn) == len(models) else f"; the {len(drawn)} best of {len(models)} models drawn"
    ax.set_title(f"{sum(m.runs for m in models)} runs in {sum(len(m.jobs) for m in models)} jobs{more}")
    if len(drawn) > 3:  # many models: the legend beside the plot, not over the curves
        fig.set_size_inches(14, 4.5)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    else:
        ax.legend(loc="lower right")
    fig.tight_layout()
    plots.save(fig, path)
    return {"file": path.name, "drawn": len(drawn), "models": len(models)}


def _optuna_results(roots: Sequence[Path]) -> list[dict[str, Any]]:
    studies = []
    for root in roots:
        path = root / "optimization_results.yaml"
        if path.is_file():
            data = _load_yaml(path) or {}
            studies.append({"source": str(path), "best_value": data.get("best_value"),
                            "best_params": data.get("best_params")})
    return studies


def report(dirs: Sequence[Path], out: Path | None = None, label_keys: Sequence[str] = (), sort: str = "order",
           plot_max: int = 10) -> dict[str, Any]:
    """Aggregate the jobs under ``dirs`` and write ``report.png``, ``report.md`` and ``report.json`` into ``out``.

    Args:
        dirs: run directories and/or Hydra multirun directories.
        out: where to write (default: ``report/`` inside the first DIR).
        label_keys: config keys that define models (see :func:`group_jobs`).
        sort: ``order`` (the sweep's job order) or ``mean`` (best model first).
        plot_max: draw at most this many models (the best ones) in ``report.png``.

    Returns:
        The contents of ``report.json`` (with ``out`` added).

    Raises:
        ReportError: a DIR that does not exist or holds no job, or a ``--label`` key that no job has.
    """
    roots = [Path(d) for d in dirs]
    for root in roots:
        if not root.is_dir():
            raise ReportError(f"{root} is not a directory (expected a run or multirun directory)")
    out = Path(out) if out is not None else roots[0] / "report"
    jobs = read_jobs(roots, skip=[out])
    readable = [job for job in jobs if job.ok]
    groups, left_out = group_jobs(readable, label_keys) if readable else ({}, [])
    failed = [job for job in jobs if not job.ok]
    models, keep_notes = build_models(groups)
    stats = [m.stats() for m in models]
    if sort == "mean":  # best first, NaN last
        order = sorted(range(len(stats)), key=lambda i: _rank(models[i].rank_value))
        stats, models = [stats[i] for i in order], [models[i] for i in order]
    notes = [n for m in models for n in _duplicate_seeds(m)] + keep_notes
    optuna = _optuna_results(roots)
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, dict[str, Any]] = {}
    for i, (metric, members) in enumerate(_by_metric(models, lambda m: m.metric).items()):
        figure = _figure(members, plot_max, out / ("report.png" if i == 0 else f"report_{metric}.png"))
        if figure is not None:
            figures[metric] = figure
    result = {
        "sources": [str(r) for r in roots],
        "models": stats,
        "failed": [{"job": job.name, "path": str(job.path), "reason": job.reason} for job in failed],
        "notes": notes,
        "optuna": optuna,
        "figures": {metric: figure["file"] for metric, figure in figures.items()},
    }
    (out / "report.json").write_text(json.dumps(result, indent=2, default=str))
    (out / "report.md").write_text(markdown(stats, failed, notes, roots, optuna, figures))
    result["out"] = str(out)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchparam.report",
        description="Aggregate run and Hydra multirun directories into report.png, report.md and report.json.")
    parser.add_argument("dirs", nargs="+", type=Path, metavar="DIR", help="run or multirun directories")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: DIR/report of the first DIR)")
    parser.add_argument("--label", action="append", default=[], metavar="KEY",
                        help="config key that defines a model, e.g. explorer or explorer.sigma (repeatable, or "
                             "comma-separated); default: same env/agent/explorer config and steps = one model")
    parser.add_argument("--sort", choices=("order", "mean"), default="order",
                        help="order of the models: the sweep's job order, or best mean first")
    parser.add_argument("--plot-max", type=int, default=10, metavar="N", help="draw at most the N best models")
    args = parser.parse_args(argv)
    label_keys = [key.strip() for value in args.label for key in value.split(",") if key.strip()]
    try:
        result = report(args.dirs, args.out, label_keys, args.sort, args.plot_max)
    except ReportError as error:
        print(f"torchparam.report: {error}", file=sys.stderr)
        return 2
    print((Path(result["out"]) / "report.md").read_text())
    if not result["models"]:
        print(f"torchparam.report: no job under {', '.join(map(str, args.dirs))} could be read "
              f"({len(result['failed'])} failed); see {result['out']}/report.md", file=sys.stderr)
        return 1
    print(f"torchparam.report: {len(result['models'])} models, {len(result['failed'])} failed jobs; "
          f"report in {result['out']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
