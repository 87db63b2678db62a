"""The application's sinks: the run directory's artifacts, checkpoints, TensorBoard and the progress bar.

Each is a :class:`~torchparam.experiment.Sink`; :func:`torchparam.app.run_experiment` chooses them
when it builds the experiment. At the end they write in the order of the list, small and valuable
first: ``summary.json``, ``metrics.npz``, ``checkpoint.pt``, then TensorBoard and the figure. Every
write failure becomes one :class:`~torchparam.errors.OutputError` naming the file, and the others
are still attempted.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from torchparam import summary as summaries
from torchparam.atomic import write_atomically
from torchparam.checkpoint import CHECKPOINT, save_checkpoint
from torchparam.errors import OutputError
from torchparam.experiment import Experiment, Sink
from torchparam.recorder import save_npz

METRICS = "metrics.npz"
SUMMARY = "summary.json"


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` as JSON atomically; an OSError becomes an :class:`OutputError` naming the file."""
    write_atomically(path, lambda f: f.write(json.dumps(data, indent=2).encode()), sync=False)


class Artifacts(Sink):
    """``summary.json`` and ``metrics.npz`` of the steps done, at the end and before every checkpoint.

    Args:
        out_dir: the run directory.
        describe: the run's ``config`` entry of ``summary.json`` (seed, runs, steps, device, groups).
        runs: the config's ``runs`` (the summary's run count before any step).
        compress: zlib-compress ``metrics.npz`` (``metrics.compress``).
        code: the ``code`` entry of ``summary.json`` (the version and commit that ran; none if not given).
    """

    def __init__(self, out_dir: Path, describe: dict[str, Any], runs: int, compress: bool = False,
                 evaluation: Any = None, code: dict[str, Any] | None = None):
        self.out_dir, self.describe, self.runs, self.compress = Path(out_dir), describe, runs, compress
        self.code = code
        self.evaluation = evaluation  # a GreedyEvaluation: its curve and final scores join the artifacts
        self.summary: dict[str, Any] = {}
        self.metrics_at: int | None = None  # the steps metrics.npz holds, once written by this process

    def arrays(self, exp: Experiment) -> dict[str, Any]:
        extra = self.evaluation.arrays() if self.evaluation is not None else {}
        return {**exp.recorder.arrays(exp.t, copy=False), **exp.per_run, **extra}  # read-only views: no copy

    def save_metrics(self, exp: Experiment) -> None:
        save_npz(self.out_dir / METRICS, self.arrays(exp), compress=self.compress)
        self.metrics_at = exp.t

    def on_end(self, exp: Experiment, status: str) -> None:
        arrays = self.arrays(exp)
        results = self.evaluation.results if self.evaluation is not None else {}
        self.summary = {"status": status, **summaries.summarize(arrays, exp.t, self.runs), **results,
                        "config": self.describe, **({"code": self.code} if self.code is not None else {})}
        errors = []
        for write in (lambda: write_json(self.out_dir / SUMMARY, self.summary), lambda: self.save_metrics(exp)):
            try:
                write()
            except OutputError as error:
                errors.append(error)
        if errors:
            raise errors[0]


class Checkpointer(Sink):
    """``checkpoint.pt`` every ``every`` steps and at the end, always after a ``metrics.npz`` of the same steps.

    The checkpoint holds state, not data: a resume reads the recorded steps back from
    ``metrics.npz`` (see :mod:`torchparam.checkpoint`).

    Args:
        out_dir: the run directory.
        artifacts: the sink that writes ``metrics.npz``.
        config_yaml: the composed config, so ``resume=RUN_DIR`` rebuilds the same experiment.
        tb_written: a callable giving the first step not yet written to TensorBoard.
        every: steps between checkpoints (0: only at the end).
        at_end: whether to write one when the loop ends (``checkpoint=false`` turns both off).
    """

    def __init__(self, out_dir: Path, artifacts: Artifacts, config_yaml: str, tb_written: Callable[[], int],
                 every: int = 0, at_end: bool = True):
        self.out_dir, self.artifacts, self.config_yaml = Path(out_dir), artifacts, config_yaml
        self.tb_written, self.every, self.at_end = tb_written, every, at_end
        self.skip_end = False  # a hard interrupt: the state may be mid-step, keep the last good checkpoint
        self.saved_at: int | None = None  # the step of the checkpoint on disk (a resume sets its start)

    def save(self, exp: Experiment) -> None:
        if self.artifacts.metrics_at != exp.t:
            self.artifacts.save_metrics(exp)
        save_checkpoint(self.out_dir / CHECKPOINT, exp, self.config_yaml, self.tb_written())  # OutputError on OSError
        self.saved_at = exp.t

    def on_steps(self, exp: Experiment, t0: int, n: int) -> None:
        if self.every and exp.t // self.every > t0 // self.every:
            self.save(exp)

    def on_end(self, exp: Experiment, status: str) -> None:
        if self.at_end and not self.skip_end and self.artifacts.metrics_at == exp.t:
            self.save(exp)


class TensorBoard(Sink):
    """Per-step means over runs to TensorBoard every ``every`` steps; at the end the tail, HParams and the figure.

    Args:
        dashboard: the writer (:class:`torchparam.dashboard.Dashboard`).
        every: steps between writes.
        artifacts: where the summary (for HParams) and the arrays come from.
        hparams: the run's hyper-parameters for the HParams tab.
        figure: whether to draw ``figures/run.png`` and log it.
        title: the figure's title.
    """

    def __init__(self, dashboard: Any, every: int, artifacts: Artifacts, hparams: dict[str, Any],
                 figure: bool = True, title: str = ""):
        self.dashboard, self.every, self.artifacts = dashboard, every, artifacts
        self.hparams, self.figure, self.title = hparams, figure, title
        self.curve_written = 0  # points of the evaluation's learning curve already in TensorBoard

    def on_start(self, exp: Experiment) -> None:
        evaluation = self.artifacts.evaluation
        self.curve_written = len(evaluation.curve) if evaluation is not None else 0  # a resume's, written before

    def on_steps(self, exp: Experiment, t0: int, n: int) -> None:
        if exp.t // self.every > t0 // self.every:
            self._guarded(lambda: self.dashboard.write(self.means(exp), exp.t))
        evaluation = self.artifacts.evaluation
        if evaluation is not None and len(evaluation.curve) > self.curve_written:
            self._guarded(lambda: self._write_curve(evaluation))

    def _write_curve(self, evaluation: Any) -> None:
        """The learning curve's new points, as they are taken: a long run shows its progress."""
        success = getattr(evaluation, "curve_success", [])
        for i in range(self.curve_written, len(evaluation.curve)):
            step = evaluation.curve_steps[i]
            self.dashboard.writer.add_scalar("eval/greedy_return", float(np.nanmean(evaluation.curve[i])), step)
            if i < len(success):
                self.dashboard.writer.add_scalar("eval/greedy_success", float(np.nanmean(success[i])), step)
        self.curve_written = len(evaluation.curve)

    @staticmethod
    def means(exp: Experiment) -> dict[str, Any]:
        """Per-step means over runs ``[1, t, ...]`` of the float quantities: what TensorBoard shows.

        The recorder keeps them as it goes, so no per-run array is read again (with
        ``metrics.store=disk`` that would map the whole spool into memory).
        """
        floats = {name for name, a in exp.recorder.arrays(exp.t, copy=False).items()
                  if np.issubdtype(a.dtype, np.floating)}
        return {name: m for name, m in exp.recorder.means(exp.t).items() if name in floats}

    def on_end(self, exp: Experiment, status: str) -> None:
        try:
            self._guarded(lambda: self._finish(exp, status))
        finally:
            self.dashboard.close()

    def _finish(self, exp: Experiment, status: str) -> None:
        from torchparam import plots

        arrays = self.artifacts.arrays(exp)
        self.dashboard.write(self.means(exp), exp.t)
        evaluation = self.artifacts.evaluation
        if evaluation is not None:
            self._write_curve(evaluation)
            for key in ("final_greedy_return", "final_greedy_success", "best_greedy_return", "best_greedy_success"):
                if key in evaluation.results:
                    self.dashboard.writer.add_scalar(f"eval/{key}", evaluation.results[key], exp.t)
        metric, value = summaries.headline(self.artifacts.summary) if self.artifacts.summary else ("", float("nan"))
        if status == "ok" and value == value:  # finished runs only: interrupted ones log at their resume
            self.dashboard.add_hparams(self.hparams, {f"summary/mean_{metric}": value})
        missing = [k for k in plots.RUN_FIGURE_NEEDS if k not in arrays]
        if self.figure and exp.t > 0 and missing:
            logging.getLogger("torchparam").warning("figure skipped: metrics.drop removed %s", missing)
        elif self.figure and exp.t > 0:
            fig = plots.run_figure(arrays, title=self.title, means=exp.recorder.means(exp.t))
            self.dashboard.add_figure("figures/run", fig)
            plots.save(fig, self.artifacts.out_dir / "figures" / "run.png")

    def _guarded(self, write: Callable[[], None]) -> None:
        try:
            write()
        except OSError as error:
            raise OutputError(f"could not write TensorBoard or figure files under {self.artifacts.out_dir}: "
                              f"{error.strerror or error}") from error


class Progress(Sink):
    """A tqdm bar on a terminal; elsewhere (a detached run, a launcher's job) a log line at most every
    ``interval`` seconds, which Hydra writes to stdout and ``run.log``, so a long run is never silent.

    Args:
        enabled: the config's ``progress``.
        tty: stderr is a terminal (draw the bar) or not (log lines).
        interval: seconds between two log lines.
        clock: the time source (tests pass a fake one).
    """

    def __init__(self, enabled: bool, tty: bool = True, interval: float = 60.0,
                 clock: Callable[[], float] = time.monotonic):
        self.enabled, self.tty, self.interval, self.clock = enabled, tty, interval, clock
        self.bar: Any = None
        self.started_at = self.last_at = 0.0
        self.first_t = 0

    def on_start(self, exp: Experiment) -> None:
        if self.enabled and self.tty:
            from tqdm import tqdm

            self.bar = tqdm(total=exp.steps, initial=exp.t, desc="torchparam", unit="step")
        self.started_at = self.last_at = self.clock()
        self.first_t = exp.t

    def on_steps(self, exp: Experiment, t0: int, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n)
        elif self.enabled:
            now = self.clock()
            if now - self.last_at >= self.interval:
                self.last_at = now
                logging.getLogger("torchparam").info(progress_line(exp.t, exp.steps, exp.t - self.first_t,
                                                                   now - self.started_at))

    def on_end(self, exp: Experiment, status: str) -> None:
        if self.bar is not None:
            self.bar.close()


def progress_line(t: int, steps: int, done: int, seconds: float) -> str:
    """``step 2500/10000 (25.0%), 50.0 steps/s, about 2m30s left`` (the rate of this process's steps)."""
    rate = done / seconds if seconds > 0 else 0.0
    line = f"step {t}/{steps} ({100 * t / steps:.1f}%), {rate:.1f} steps/s"
    if rate > 0:
        left = round((steps - t) / rate)
        hours, rest = divmod(left, 3600)
        line += f", about {f'{hours}h' if hours else ''}{rest // 60}m{rest % 60:02d}s left"
    return line
