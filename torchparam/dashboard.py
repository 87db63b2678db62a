"""The TensorBoard writer: per-step means over runs, the Figure-1 layout, the config and figures."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Iterable

import numpy as np
from torch.utils.tensorboard import SummaryWriter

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


def tag_of(name: str) -> str:
    """TensorBoard tag of a metrics array: known names by :data:`TAGS`, others ``a_b`` -> ``a/b``."""
    return TAGS.get(name, name.replace("_", "/", 1))


class Dashboard:
    """Writes recorded trajectories to TensorBoard incrementally (never from inside the step loop).

    Args:
        log_dir: the ``tb/`` folder of the run.
        num_actions: K, for per-action tag names.
    """

    def __init__(self, log_dir: Path, num_actions: int):
        self.writer = SummaryWriter(log_dir=str(log_dir))
        self.names = action_names(num_actions)
        self.written = 0
        self._layout(num_actions)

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

    def write(self, arrays: dict[str, np.ndarray], upto: int, skip: Iterable[str] = ()) -> None:
        """Log steps ``[written, upto)`` of every per-run float array as its mean over runs."""
        skip = set(skip)
        for name, arr in arrays.items():
            if name in skip or arr.ndim < 2 or not np.issubdtype(arr.dtype, np.floating):
                continue
            part = arr[:, self.written:upto]
            with warnings.catch_warnings():  # all-NaN columns (no episode ended) stay NaN quietly
                warnings.simplefilter("ignore", RuntimeWarning)
                mean = np.nanmean(part, axis=0)
            tag = tag_of(name)
            if mean.ndim == 1:
                self._scalars(tag, mean)
            elif mean.ndim == 2:
                labels = self.names if mean.shape[1] == len(self.names) else [str(j) for j in range(mean.shape[1])]
                for j, label in enumerate(labels):
                    self._scalars(f"{tag}/{label}", mean[:, j])
        self.written = upto
        self.writer.flush()

    def _scalars(self, tag: str, values: np.ndarray) -> None:
        for i, v in enumerate(values.tolist()):
            self.writer.add_scalar(tag, v, self.written + i)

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
