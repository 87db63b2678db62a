"""The TensorBoard writer: per-step means over runs, the Figure-1 layout, the config and figures."""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from torchparam.spaces import action_names

#: metrics.npz arrays and their TensorBoard tags; per-action arrays ``[R, T, K]`` get ``/aK`` suffixes.
TAGS = {
    "engagement": "env/engagement",
    "reward": "env/reward",
    "beta": "explore/beta",
    "sigma": "explore/sigma",
    "theta": "agent/theta",
    "prob": "agent/prob",
    "td_error": "agent/td_error",
    "q_error": "agent/q_error",
    "q": "agent/q",
    "value": "agent/value",
    "clipped": "env/clipped_fraction",
}

#: TensorBoard's default reservoir: it keeps (and shows) this many points of each scalar tag.
POINTS = 1000


def tag_of(name: str, tags: Mapping[str, str] | None = None) -> str:
    """TensorBoard tag of a metrics array.

    ``tags`` (array name -> tag) comes first, because the ``a_b`` -> ``a/b`` guess cannot tell
    which underscore was a slash; then :data:`TAGS`; then the first underscore becomes a slash.
    """
    if tags and name in tags:
        return tags[name]
    return TAGS.get(name, name.replace("_", "/", 1))


def sampled_steps(steps: int, points: int | None) -> np.ndarray:
    """At most ``points`` evenly spaced steps of ``[0, steps)``, the last one included; all if ``points`` is 0/None.

    TensorBoard keeps :data:`POINTS` per tag anyway, so writing more only costs time and disk.
    """
    if steps < 0:
        raise ValueError(f"Dashboard steps must be >= 0, got {steps}")
    if not points or points >= steps:
        return np.arange(steps)
    if points == 1:
        return np.array([steps - 1])
    return np.round(np.linspace(0, steps - 1, points)).astype(np.int64)  # distinct: spacing >= 1


class Dashboard:
    """Writes recorded trajectories to TensorBoard incrementally (never from inside the step loop).

    Each :meth:`write` logs the mean over runs of every float ``[R, T]`` / ``[R, T, K]`` array, as
    one event per step holding all tags (one proto per step instead of one ``add_scalar`` per value).
    With ``steps`` known, only ``points`` evenly spaced steps are written (the last step among them),
    which is what TensorBoard would keep of a longer series anyway.

    Args:
        log_dir: the ``tb/`` folder of the run.
        num_actions: K, for per-action tag names.
        steps: the run's total steps; ``None`` writes every step (the points are spread over ``[0, steps)``).
        points: most points per tag; 0 or ``None`` writes every step.
        tags: array name -> TensorBoard tag, for names whose slashes became underscores
            (the explorer's statistics: ``{"meta_r_short": "meta/r_short"}``).

    >>> dash = Dashboard(tmp / "tb", 6, steps=5000)  # doctest: +SKIP
    >>> dash.write(recorder.arrays(500), 500)         # doctest: +SKIP
    """

    def __init__(self, log_dir: Path, num_actions: int, steps: int | None = None, points: int | None = POINTS,
                 tags: Mapping[str, str] | None = None):
        from torch.utils.tensorboard import SummaryWriter  # lazy: TensorBoard costs ~0.1-0.5 s to import

        self.writer = SummaryWriter(log_dir=str(log_dir))
        self.names = action_names(num_actions)
        self.written = 0
        self.steps, self.points = steps, points
        self.tags = dict(tags or {})
        self._sampled = None if steps is None else sampled_steps(steps, points)
        self._layout(num_actions)

    def tag_of(self, name: str) -> str:
        """This dashboard's tag of a metrics array (its ``tags`` mapping first, then :func:`tag_of`)."""
        return tag_of(name, self.tags)

    def _layout(self, num_actions: int) -> None:
        per_action = lambda tag: [f"{tag}/{a}" for a in self.names]  # noqa: E731
        self.writer.add_custom_scalars({
            "Figure 1": {
                "engagement": ["Multiline", ["env/engagement", "env/reward"]],
                "learned parameters theta": ["Multiline", per_action("agent/theta")],
                "action probabilities": ["Multiline", per_action("agent/prob")],
                "exploration": ["Multiline", ["explore/beta", "explore/sigma"]],
            }
        })

    def add_config(self, yaml_text: str) -> None:
        self.writer.add_text("config", "```yaml\n" + yaml_text + "\n```", 0)

    def steps_between(self, start: int, stop: int) -> np.ndarray:
        """The steps of ``[start, stop)`` this dashboard writes."""
        if self._sampled is None or self.steps is None:  # both or neither: the steps are sampled when given
            return np.arange(start, stop)
        if stop > self.steps:
            raise ValueError(f"Dashboard.write: upto must be <= steps={self.steps} given to the Dashboard, got {stop}")
        lo, hi = np.searchsorted(self._sampled, [start, stop])
        return self._sampled[lo:hi]

    def write(self, arrays: dict[str, np.ndarray], upto: int, skip: Iterable[str] = ()) -> None:
        """Log steps ``[written, upto)`` (those sampled) of every per-run float array as its mean over runs.

        Means of all-NaN columns (no episode ended) stay NaN. Arrays that are not floats of at least
        ``[R, upto]`` (per-run values, integer choices) are left out.
        """
        skip = set(skip)
        steps = self.steps_between(self.written, upto)
        tags, columns = [], []
        for name, arr in arrays.items():
            if name in skip or arr.ndim < 2 or not np.issubdtype(arr.dtype, np.floating):
                continue
            if not len(steps) or arr.shape[1] < upto:  # not a trajectory [R, T, ...] of these steps
                continue
            with warnings.catch_warnings():  # all-NaN columns (no episode ended) stay NaN quietly
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(arr[:, steps], axis=0)  # [S] or [S, K]
            tag = self.tag_of(name)
            if mean.ndim == 1:
                tags.append(tag)
                columns.append(mean[:, None])
            elif mean.ndim == 2:
                labels = self.names if mean.shape[1] == len(self.names) else [str(j) for j in range(mean.shape[1])]
                tags += [f"{tag}/{label}" for label in labels]
                columns.append(mean)
        if tags:
            self._events(steps, tags, np.concatenate(columns, axis=1, dtype=np.float64))
        self.written = upto
        self.writer.flush()

    def _events(self, steps: np.ndarray, tags: list[str], values: np.ndarray) -> None:
        """One event per step holding ``values[i, j]`` under ``tags[j]``: what ``add_scalar`` writes, in bulk."""
        from tensorboard.compat.proto.event_pb2 import Event
        from tensorboard.compat.proto.summary_pb2 import Summary

        event_writer = self.writer._get_file_writer().event_writer
        wall = time.time()
        for step, row in zip(steps.tolist(), values.tolist()):
            summary = Summary(value=[Summary.Value(tag=tag, simple_value=v) for tag, v in zip(tags, row)])
            event_writer.add_event(Event(wall_time=wall, step=step, summary=summary))

    def add_figure(self, tag: str, figure) -> None:
        self.writer.add_figure(tag, figure, self.written, close=False)

    def add_hparams(self, hparams: dict, metrics: dict) -> None:
        """Log the run's hyper-parameters and final metrics for TensorBoard's HParams tab, in this run's ``tb/``.

        Unlike ``SummaryWriter.add_hparams`` this writes no sub-folder, so each job of a sweep is one
        HParams session beside its own scalars. Values that are not numbers, booleans or strings
        (lists, None) are logged as JSON text; metrics are also written as scalars at the last step.

        Args:
            hparams: ``{"explorer.sigma": 19.0, "seed": 0, ...}`` (see :func:`torchparam.hparams.run_hparams`).
            metrics: ``{"summary/mean_engagement": 6.1, ...}``.
        """
        from torch.utils.tensorboard.summary import hparams as hparams_summary

        from torchparam.hparams import scalar

        values = {key: scalar(value) for key, value in hparams.items()}
        metrics = {key: float(value) for key, value in metrics.items()}
        file_writer = self.writer._get_file_writer()
        for summary in hparams_summary(values, metrics):
            file_writer.add_summary(summary, self.written)
        for tag, value in metrics.items():
            self.writer.add_scalar(tag, value, self.written)
        self.writer.flush()

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()
