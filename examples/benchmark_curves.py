"""Learning curves of finished deep-benchmark runs, side by side: one figure, one table, one JSON.

Each run directory holds the greedy curve the run recorded (``metrics.npz``: ``eval_step``,
``eval_greedy_success`` or ``eval_greedy_return``, one row per run on the run axis) and, when it ended, its
final evaluation (``summary.json``: ``final_greedy_*_per_run`` after ``env_steps``). Blocks of different
sizes, seeds or lengths can share a figure; the table says how many runs each line averages. The sd is
the sample sd over runs (ddof 1, as in docs/BENCHMARKS.md; 0 for one run). ``LABEL=DIR1,DIR2`` pools the
runs of several directories of one protocol (blocks of other seeds) into one line: their curves must be
taken at the same steps. ``--kept FILE.json`` draws the rows of an earlier run of this script beside the
new blocks, from the numbers that file kept (its run directories may be gone); ``--kept FILE.json#LABEL``
draws that one row. Kept rows cannot be pooled. ``--paired LABEL`` adds a table of every other block's final
evaluation minus LABEL's, run by run (:func:`torchparam.stats.paired_difference`: the mean difference, its
standard error, Student's paired t and two-sided p, how many runs ahead): blocks of the same ``seed`` and
``runs`` (and the same networks) start run r from the same weights, so only what changed differs. A block of
another size, or of other seeds (``seeds``: the ``[seed, runs]`` of each block pooled into a row, read from
``summary.json``; kept rows from before this option have none, and are paired unchecked), is listed as not
paired, with the reason. ``--paired-at STEP`` (repeatable, with ``--paired``) pairs the curves' points at STEP
the same way, one table per step: the 100 greedy episodes of a curve point are a noisier measure than the
final 1000, and the pairing removes what the starting weights share.

    python -m torchparam.run experiment=bench_goal runs=3 seed=21000 steps=75000 hydra.run.dir=outputs/preset
    python -m torchparam.run experiment=bench_goal runs=3 seed=21000 steps=75000 explorer=meta_state \\
        hydra.run.dir=outputs/meta_state
    python examples/benchmark_curves.py preset=outputs/preset meta_state=outputs/meta_state \\
        --figure outputs/goal_curves.png --json outputs/goal_curves.json
    python examples/benchmark_curves.py --kept outputs/goal_curves.json fixed=outputs/fixed \\
        --figure outputs/goal_curves_3.png --json outputs/goal_curves_3.json
    python examples/benchmark_curves.py preset=outputs/preset meta_state=outputs/meta_state --paired preset
    python examples/benchmark_curves.py preset=outputs/preset meta_state=outputs/meta_state --paired preset \\
        --paired-at 25000 --paired-at 50000
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from torchparam import plots
from torchparam.plots import sample_sd
from torchparam.stats import paired_difference

METRICS = ("success", "return")


@dataclass
class Curve:
    """One block of runs: its greedy curve ``[R, E]`` at ``steps [E]``, and its final evaluation if it has one."""

    steps: np.ndarray
    values: np.ndarray
    final_step: int | None = None
    final: np.ndarray | None = None
    seeds: list[list[int]] | None = None  # [seed, runs] of each block pooled here, when every summary.json says it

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
        if self.seeds is not None:
            out["seeds"] = self.seeds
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
        seed = (s.get("config") or {}).get("seed")
        known = isinstance(seed, int) and not isinstance(seed, bool)
        curve.seeds = [[seed, int(curve.values.shape[0])]] if known else None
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
    seeds = None if any(c.seeds is None for c in curves) else [s for c in curves for s in c.seeds or []]
    finals = [c for c in curves if c.final is not None]
    if len(finals) != len(curves) or len({c.final_step for c in finals}) > 1:
        return Curve(first.steps, values, seeds=seeds)  # a final evaluation only where every block has one
    return Curve(first.steps, values, first.final_step, np.concatenate([c.final for c in finals]), seeds)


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


def paired(rows: dict[str, dict], base: str, at: int | None = None) -> dict[str, dict | str]:
    """Every other row's final evaluation (or with ``at``, its curve point at step ``at``) minus ``base``'s,
    run by run, or the reason it does not pair.

    Raises:
        ValueError: naming ``--paired`` (or ``--paired-at``), when ``base`` is not a row, or has no final
            evaluation per run (no per-run curve point at ``at``).
    """
    if base not in rows:
        raise ValueError(f"--paired {base}: expected the label of a block, one of {sorted(rows)}")
    ref = rows[base]
    ref_values = per_run_values(ref, at)
    if isinstance(ref_values, str):
        if at is None:
            raise ValueError(f"--paired {base}: expected a block with a final evaluation per run (summary.json's "
                             f"final_greedy_*_per_run), got {'none' if 'final_per_run' not in ref else ref_values}")
        raise ValueError(f"--paired-at {at}: expected block {base!r} to have a per-run curve point at that step, "
                         f"got {ref_values}")
    out: dict[str, dict | str] = {}
    for label, r in rows.items():
        if label == base:
            continue
        values = per_run_values(r, at)
        if isinstance(values, str):
            out[label] = f"not paired: {values}"
        elif r["runs"] != ref["runs"]:
            out[label] = (f"not paired: {r['runs']} runs against {ref['runs']} (blocks of other sizes start "
                          "from other weights)")
        elif "seeds" in r and "seeds" in ref and r["seeds"] != ref["seeds"]:
            out[label] = f"not paired: [seed, runs] {r['seeds']} against {ref['seeds']}"
        else:
            out[label] = paired_difference(ref_values, values) | {"seeds_checked": "seeds" in r and "seeds" in ref}
    return out


def per_run_values(row: dict, at: int | None) -> list[float] | str:
    """The row's final evaluation per run (``at`` None) or its curve point at step ``at`` per run, or why not."""
    if at is None:
        if "final_per_run" not in row:
            return "no final evaluation per run"
        if len(row["final_per_run"]) != row["runs"]:
            return f"a final evaluation of {len(row['final_per_run'])} runs in a row of {row['runs']} runs"
        return row["final_per_run"]
    if "per_run" not in row:
        return "no per-run curve (a kept row from before per-run curves were kept)"
    if len(row["per_run"]) != row["runs"]:
        return f"a per-run curve of {len(row['per_run'])} runs in a row of {row['runs']} runs"
    if any(len(run) != len(row["steps"]) for run in row["per_run"]):
        return f"a per-run curve with rows of other lengths than its {len(row['steps'])} steps"
    if at not in row["steps"]:
        return f"no curve point at step {at:,} (its steps: {row['steps']})"
    i = row["steps"].index(at)
    return [run[i] for run in row["per_run"]]


def paired_table(pairs: dict[str, dict | str], base: str, at: int | None = None) -> str:
    """A Markdown table of :func:`paired`'s differences (``at``: of the curve point at that step)."""
    what = "final" if at is None else f"at {at:,} steps"
    lines = [f"| block minus {base}, {what} | per run | mean (se) | t | p (two-sided) | ahead / behind |",
             "| --- | --- | --- | --- | --- | --- |"]
    for label, d in pairs.items():
        if isinstance(d, str):
            lines.append(f"| {label} | {d} | | | | |")
            continue
        per_run = ", ".join(f"{x:+.3f}" for x in d["differences"])
        se, t, p = (("-", "-", "-") if d["se"] is None else (f"{d['se']:.3f}", f"{d['t']:.2f}", f"{d['p']:.3g}"))
        mark = "" if d["seeds_checked"] else " (seeds unchecked)"
        lines.append(f"| {label}{mark} | {per_run} | {d['mean']:+.3f} ({se}) | {t} | {p} | "
                     f"{d['ahead']} / {d['behind']} of {d['runs']} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("blocks", nargs="*", type=parse_pair, metavar="LABEL=RUN_DIR[,RUN_DIR...]")
    parser.add_argument("--kept", action="append", default=[], metavar="FILE.json[#LABEL]",
                        help="rows of an earlier --json output (or its row LABEL) to draw first (repeatable)")
    parser.add_argument("--metric", choices=METRICS, default="success")
    parser.add_argument("--figure", type=Path, default=None, help="PNG to write (none by default)")
    parser.add_argument("--json", type=Path, default=None, help="the plotted numbers, to keep beside the figure")
    parser.add_argument("--paired", default=None, metavar="LABEL",
                        help="also the other blocks' final evaluations minus LABEL's, run by run")
    parser.add_argument("--paired-at", type=int, action="append", default=[], metavar="STEP",
                        help="with --paired, the same for the curve points at STEP (repeatable)")
    args = parser.parse_args(argv)
    if args.paired_at and args.paired is None:
        parser.error(f"--paired-at {args.paired_at[0]}: expected --paired LABEL too (the block to subtract)")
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
    # a bad label or step stops before any output; with --paired-at, a base stopped before its final evaluation
    # still pairs its curve points
    steps: list[int | None] = list(dict.fromkeys(args.paired_at))
    no_final = args.paired in rows and "final_per_run" not in rows[args.paired]
    if args.paired is not None and not (steps and no_final):
        steps.append(None)
    tables = [] if args.paired is None else [(at, paired(rows, args.paired, at)) for at in steps]
    print(table(rows))
    for at, pairs in tables:
        print()
        print(paired_table(pairs, args.paired, at))
    if tables and steps[-1] is not None:
        print(f"\n(no final table: block {args.paired!r} has no final evaluation per run)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    if args.figure:
        fig = plots.eval_curve_figure(rows, ylabel=f"greedy {args.metric}")
        plots.save(fig, args.figure)
    return rows


if __name__ == "__main__":
    main()
