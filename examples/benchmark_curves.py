"""Learning curves of finished deep-benchmark runs, side by side: one figure, one table, one JSON.

Each run directory holds the greedy curve the run recorded (``metrics.npz``: ``eval_step``,
``eval_greedy_success`` or ``eval_greedy_return``, one row per run on the run axis) and, when it ended, its
final evaluation (``summary.json``: ``final_greedy_*_per_run`` after ``env_steps``). Blocks of different
sizes, seeds or lengths can share a figure; the table says how many runs each line averages. The sd is
the sample sd over runs (ddof 1, as in docs/BENCHMARKS.md; 0 for one run). ``LABEL=DIR1,DIR2`` pools the
runs of several directories of one protocol (blocks of other seeds) into one line: their curves must be
taken at the same steps. ``--kept FILE.json`` draws the rows of an earlier run of this script beside the
new blocks, from the numbers that file kept (its run directories may be gone); ``--kept FILE.json#LABEL``
draws that one row. Kept rows cannot be pooled.

    python -m torchparam.run experiment=bench_goal runs=3 seed=21000 steps=75000 hydra.run.dir=outputs/preset
    python -m torchparam.run experiment=bench_goal runs=3 seed=21000 steps=75000 explorer=meta_state \\
        hydra.run.dir=outputs/meta_state
    python examples/benchmark_curves.py preset=outputs/preset meta_state=outputs/meta_state \\
        --figure outputs/goal_curves.png --json outputs/goal_curves.json
    python examples/benchmark_curves.py --kept outputs/goal_curves.json fixed=outputs/fixed \\
        --figure outputs/goal_curves_3.png --json outputs/goal_curves_3.json
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from torchparam import plots
from torchparam.plots import sample_sd

METRICS = ("success", "return")


@dataclass
class Curve:
    """One block of runs: its greedy curve ``[R, E]`` at ``steps [E]``, and its final evaluation if it has one."""

    steps: np.ndarray
    values: np.ndarray
    final_step: int | None = None
    final: np.ndarray | None = None

    def row(self) -> dict:
        """The numbers the table and the JSON report: means and sds over runs.

        Kept to 6 decimals, so that the table's 3 do not round twice (0.99946 -> 0.9995 -> 1.000).
        """
        out = {"runs": int(self.values.shape[0]), "steps": self.steps.tolist(),
               "mean": self.values.mean(0).round(6).tolist(), "sd": sample_sd(self.values).round(6).tolist(),
               "per_run": self.values.round(6).tolist()}
        if self.final is not None:
            out |= {"final_step": self.final_step, "final_per_run": self.final.round(6).tolist(),
                    "final_mean": round(float(self.final.mean()), 6),
                    "final_sd": round(float(sample_sd(self.final)), 6)}
        return out


def read_curve(run_dir: Path | str, metric: str = "success") -> Curve:
    """The greedy curve of one run directory, and its final evaluation when ``summary.json`` has one.

    Raises:
        ValueError: naming the directory and the array, when the run recorded no such curve (a run
            without ``evaluate.every``, or ``metric=success`` without ``evaluate.success_return``).
    """
    if metric not in METRICS:
        raise ValueError(f"metric: expected one of {METRICS}, got {metric!r}")
    run_dir = Path(run_dir)
    name = f"eval_greedy_{metric}"
    if not (run_dir / "metrics.npz").is_file():
        raise ValueError(f"{run_dir}: expected a run directory with metrics.npz, found none")
    with np.load(run_dir / "metrics.npz", allow_pickle=False) as z:
        if "eval_step" not in z.files or name not in z.files:
            raise ValueError(f"{run_dir / 'metrics.npz'}: expected arrays eval_step and {name}, found "
                             f"{sorted(k for k in z.files if k.startswith('eval'))} (run with evaluate.every"
                             f"{' and evaluate.success_return' if metric == 'success' else ''})")
        curve = Curve(np.asarray(z["eval_step"]), np.atleast_2d(np.asarray(z[name], dtype=float)))
    summary = run_dir / "summary.json"
    if summary.is_file():
        s = json.loads(summary.read_text())
        per_run = s.get(f"final_greedy_{metric}_per_run")
        if per_run is not None:
            curve.final_step, curve.final = int(s["env_steps"]), np.asarray(per_run, dtype=float)
    return curve


def pool(curves: list[Curve], label: str) -> Curve:
    """The runs of several blocks of one protocol as one block (their run axes joined).

    Raises:
        ValueError: naming the label, when the blocks' curves or final evaluations were taken at other steps.
    """
    first = curves[0]
    for c in curves[1:]:
        if c.steps.tolist() != first.steps.tolist():
            raise ValueError(f"{label}: expected every pooled block's curve at the same steps, got "
                             f"{first.steps.tolist()} and {c.steps.tolist()}")
    values = np.concatenate([c.values for c in curves])
    finals = [c for c in curves if c.final is not None]
    if len(finals) != len(curves) or len({c.final_step for c in finals}) > 1:
        return Curve(first.steps, values)  # a final evaluation only where every block has one, at one step
    return Curve(first.steps, values, first.final_step, np.concatenate([c.final for c in finals]))


def read_kept(spec: str) -> dict[str, dict]:
    """The rows an earlier run of this script wrote with ``--json`` (``FILE.json``, or ``FILE.json#LABEL`` for one).

    Raises:
        ValueError: naming the file and the row, when a row lacks a number the figure and the table need, or
            the label is not in the file.
    """
    path, _, only = spec.partition("#")
    rows = json.loads(Path(path).read_text())
    if not isinstance(rows, dict):
        raise ValueError(f"{path}: expected an object of rows by label (a --json output), got {type(rows).__name__}")
    for label, r in rows.items():
        need = ("runs", "steps", "mean", "sd")
        if not isinstance(r, dict):
            raise ValueError(f"{path}: row {label!r} is a {type(r).__name__}, expected an object with {list(need)}")
        need += ("final_step", "final_sd") if "final_mean" in r else ()
        missing = [k for k in need if k not in r]
        if missing:
            raise ValueError(f"{path}: row {label!r} lacks {missing} (expected a --json output of this script)")
    if only:
        if only not in rows:
            raise ValueError(f"--kept {spec}: expected a label of {path}, one of {sorted(rows)}; got {only!r}")
        return {only: rows[only]}
    return rows


def parse_pair(text: str) -> tuple[str, list[Path]]:
    """``LABEL=DIR`` or ``LABEL=DIR1,DIR2,...`` from the command line."""
    label, sep, paths = text.partition("=")
    dirs = [Path(p) for p in paths.split(",") if p]
    if not sep or not label or not dirs:
        raise argparse.ArgumentTypeError(f"expected LABEL=RUN_DIR[,RUN_DIR...], got {text!r}")
    return label, dirs


def table(rows: dict[str, dict]) -> str:
    """A Markdown table: each block's curve as mean over runs, its final mean +- sd."""
    lines = ["| block | runs | curve (mean over runs) | final (mean +- sd) |", "| --- | --- | --- | --- |"]
    for label, r in rows.items():
        curve = ", ".join(f"{m:.3f}" for m in r["mean"])
        final = f"{r['final_mean']:.3f} +- {r['final_sd']:.3f} at {r['final_step']:,}" if "final_mean" in r else "-"
        lines.append(f"| {label} | {r['runs']} | {curve} | {final} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("blocks", nargs="*", type=parse_pair, metavar="LABEL=RUN_DIR[,RUN_DIR...]")
    parser.add_argument("--kept", action="append", default=[], metavar="FILE.json[#LABEL]",
                        help="rows of an earlier --json output (or its row LABEL) to draw first (repeatable)")
    parser.add_argument("--metric", choices=METRICS, default="success")
    parser.add_argument("--figure", type=Path, default=None, help="PNG to write (none by default)")
    parser.add_argument("--json", type=Path, default=None, help="the plotted numbers, to keep beside the figure")
    args = parser.parse_args(argv)
    rows: dict[str, dict] = {}

    def claim(label: str, source: str) -> None:
        if label in rows:
            raise ValueError(f"{source}: label {label!r} is already drawn; expected each label once")

    for path in args.kept:
        for label, r in read_kept(path).items():
            claim(label, f"--kept {path}")
            rows[label] = r
    for label, dirs in args.blocks:
        claim(label, f"{label}={','.join(map(str, dirs))}")
        rows[label] = pool([read_curve(d, args.metric) for d in dirs], label).row()
    if not rows:
        parser.error("expected at least one LABEL=RUN_DIR block or --kept FILE.json")
    print(table(rows))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    if args.figure:
        fig = plots.eval_curve_figure(rows, ylabel=f"greedy {args.metric}")
        plots.save(fig, args.figure)
    return rows


if __name__ == "__main__":
    main()
