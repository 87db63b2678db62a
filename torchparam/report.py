"""``python -m torchparam.report DIR [DIR ...]``: one table, plot and JSON over run and sweep directories.

Every job found under the DIRs (a folder holding ``.hydra/config.yaml``, or a ``summary.json``) is read;
jobs that describe the same model (the same ``env``, ``agent`` and ``explorer`` config and the same
number of steps; seeds and ``runs`` may differ) are one population: their runs are concatenated along
the run axis, so 4 jobs of ``runs=250`` with different seeds are one model of 1000 runs. Each model
gets one line in ``report.png`` (mean +- sd over runs, Figure-2 style), one row in ``report.md``
(mean engagement per schedule phase and overall, with the sd over runs and the number of runs) and
an entry in ``report.json``. Failed jobs are named with their reason and never stop the report.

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from torchparam import plots
from torchparam.hparams import MODEL_GROUPS, flatten

#: overrides that never distinguish models: the run axis and bookkeeping
POPULATION_KEYS = ("seed", "runs")
#: metrics.npz arrays ``[R]`` of a grid swept on the run axis (``sweep.explorer.sigma=[...]``)
GRID_PREFIX = "sweep_"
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

    @property
    def ok(self) -> bool:
        return self.reason is None

    @property
    def steps(self) -> int:
        return int(self.arrays[metric_of(self.arrays)].shape[1])


@dataclass
class Model:
    """Jobs that ran the same model, their runs concatenated along the run axis."""

    label: str
    jobs: list[Job]
    metric: str
    values: np.ndarray                 # [R, T]
    optimal_action: np.ndarray | None  # [T]
    optimal_param: np.ndarray | None   # [T]

    @property
    def runs(self) -> int:
        return int(self.values.shape[0])

    def stats(self) -> dict[str, Any]:
        """Mean over runs and steps, overall and per schedule phase, with the sd over runs of the per-run means."""
        out: dict[str, Any] = {
            "label": self.label, "metric": self.metric, "runs": self.runs, "steps": int(self.values.shape[1]),
            "jobs": [job.name for job in self.jobs], "seeds": [job.config.get("seed") for job in self.jobs],
            "mean": _mean(self.values), "sd_over_runs": _sd_over_runs(self.values), "phases": [],
        }
        if self.optimal_action is not None:
            bounds = [0, *plots.switch_steps(self.optimal_action, self.optimal_param), self.values.shape[1]]
            out["phases"] = [
                {"start": a, "stop": b, "action": f"a{int(self.optimal_action[a]) + 1}",
                 "param": float(self.optimal_param[a]),
                 "mean": _mean(self.values[:, a:b]), "sd_over_runs": _sd_over_runs(self.values[:, a:b])}
                for a, b in zip(bounds[:-1], bounds[1:])
            ]
        return out


def _mean(values: np.ndarray) -> float:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.nanmean(values))


def _sd_over_runs(values: np.ndarray) -> float:
    """The sd over runs of each run's mean (numpy's std, ddof=0, as in each run's summary.json)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.nanstd(np.nanmean(values, axis=1)))


def metric_of(arrays: dict[str, np.ndarray]) -> str:
    return "engagement" if "engagement" in arrays else "reward"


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
                job.arrays = {k: data[k] for k in data.files
                              if k in ("engagement", "reward", "optimal_action", "optimal_param")
                              or k.startswith(GRID_PREFIX)}
        except (OSError, ValueError) as error:
            job.reason = f"metrics.npz unreadable: {type(error).__name__}: {error}"
            return job
        if "engagement" not in job.arrays and "reward" not in job.arrays:
            job.reason = "metrics.npz has neither 'engagement' nor 'reward'"
        elif job.arrays[metric_of(job.arrays)].ndim != 2 or job.steps == 0:
            job.reason = f"metrics.npz '{metric_of(job.arrays)}' is not [R, T] with T > 0"
    return job


def split_grid(job: Job) -> list[Job]:
    """A job that swept a grid on its run axis (``sweep_GROUP.NAME`` arrays ``[R]``) as one part per grid point.

    Each part keeps that point's runs, its config holds the point's values, and ``GROUP.NAME=VALUE``
    joins its overrides, so parts group and label like jobs of a Hydra sweep over those keys.
    """
    keys = sorted(k for k in job.arrays if k.startswith(GRID_PREFIX))
    metric = metric_of(job.arrays)
    runs = job.arrays[metric].shape[0]
    if not keys or any(job.arrays[k].shape != (runs,) for k in keys):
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
        arrays = {k: v for k, v in job.arrays.items() if not k.startswith(GRID_PREFIX)}
        arrays[metric] = job.arrays[metric][mask]
        point = ",".join(f"{k}={v:g}" for k, v in values.items())
        parts.append(Job(f"{job.name}[{point}]", job.path, config,
                         [*job.overrides, *(f"{k}={v:g}" for k, v in values.items())], job.choices, job.summary,
                         None, arrays))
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
    left_out: list[Job] = []
    for label, members in groups.items():
        steps = members[0].steps
        for job in [j for j in members if j.steps != steps]:
            job.reason = f"T={job.steps} steps, but the model '{label}' has T={steps} (job {members[0].name})"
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
                 and not _override_key(o).startswith("hydra")] for job in jobs]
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


def build_models(groups: dict[str, list[Job]]) -> list[Model]:
    models = []
    for label, members in groups.items():
        if not members:
            continue
        metric = metric_of(members[0].arrays)
        values = np.concatenate([job.arrays[metric].astype(np.float64) for job in members], axis=0)
        head = members[0].arrays
        models.append(Model(label, members, metric, values, head.get("optimal_action"), head.get("optimal_param")))
    return models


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


def markdown(stats: list[dict[str, Any]], failed: list[Job], notes: list[str], sources: Sequence[Path],
             optuna: list[dict[str, Any]], plotted: int) -> str:
    metric = stats[0]["metric"] if stats else "engagement"
    lines = ["# torchparam report", "", "Sources: " + ", ".join(f"`{s}`" for s in sources), ""]
    if stats:
        lines += [f"Mean {metric} over runs and steps, ± the sd over runs of each run's mean; "
                  f"runs = R summed over the model's jobs.", ""]
        phase_lists = [[_phase_name(p) for p in s["phases"]] for s in stats]
        same_phases = all(p == phase_lists[0] for p in phase_lists) and bool(phase_lists[0])
        header = ["model", "runs", "jobs", f"mean {metric}"]
        if same_phases:
            header += phase_lists[0]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for s in stats:
            row = [s["label"].replace("|", "\\|"), str(s["runs"]), str(len(s["jobs"])),
                   _cell(s["mean"], s["sd_over_runs"])]
            if same_phases:
                row += [_cell(p["mean"], p["sd_over_runs"]) for p in s["phases"]]
            lines.append("| " + " | ".join(row) + " |")
        if not same_phases and any(s["phases"] for s in stats):
            lines += ["", "Per phase:", "", "| model | phase | mean |", "|---|---|---|"]
            for s in stats:
                lines += [f"| {s['label']} | {_phase_name(p)} | {_cell(p['mean'], p['sd_over_runs'])} |"
                          for p in s["phases"]]
        lines += ["", "Jobs per model:", ""]
        lines += [f"- {s['label']}: {', '.join(s['jobs'])} (seeds {', '.join(map(str, s['seeds']))})" for s in stats]
        shown = "" if plotted == len(stats) else f" (the {plotted} best of {len(stats)} models)"
        lines += ["", f"![{metric}](report.png){shown}", ""]
    for study in optuna:
        lines += [f"Optuna ({study['source']}): best value {study.get('best_value')}, "
                  f"best params {study.get('best_params')}", ""]
    lines += [f"## Failed jobs ({len(failed)})", ""]
    lines += [f"- `{job.name}`: {job.reason}" for job in failed] or ["none"]
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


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
    models = build_models(groups)
    stats = [m.stats() for m in models]
    if sort == "mean":  # best first, NaN last
        order = sorted(range(len(stats)), key=lambda i: _rank(stats[i]["mean"]))
        stats, models = [stats[i] for i in order], [models[i] for i in order]
    notes = [n for m in models for n in _duplicate_seeds(m)]
    optuna = _optuna_results(roots)
    out.mkdir(parents=True, exist_ok=True)
    best_first = sorted(models, key=lambda m: _rank(_mean(m.values)))[:plot_max] if len(models) > plot_max else models
    if models:
        shown = {m.label for m in best_first}
        curves = {m.label: m.values for m in models if m.label in shown}
        head = models[0]
        switches = [] if head.optimal_action is None else plots.switch_steps(head.optimal_action, head.optimal_param)
        fig = plots.comparison_figure(curves, switches, ylabel=head.metric)
        ax = fig.axes[0]
        drawn = "" if len(curves) == len(models) else f"; the {len(curves)} best of {len(models)} models drawn"
        ax.set_title(f"{sum(m.runs for m in models)} runs in {sum(len(m.jobs) for m in models)} jobs{drawn}")
        if len(curves) > 3:  # many models: the legend beside the plot, not over the curves
            fig.set_size_inches(14, 4.5)
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
        fig.tight_layout()
        plots.save(fig, out / "report.png")
    result = {
        "sources": [str(r) for r in roots],
        "models": stats,
        "failed": [{"job": job.name, "path": str(job.path), "reason": job.reason} for job in failed],
        "notes": notes,
        "optuna": optuna,
    }
    (out / "report.json").write_text(json.dumps(result, indent=2, default=str))
    (out / "report.md").write_text(markdown(stats, failed, notes, roots, optuna, len(best_first)))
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
