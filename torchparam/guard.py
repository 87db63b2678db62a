"""The finite guard: stop a run at its first NaN or infinite value, naming the quantity, the run and the step."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch

from torchparam.errors import NumericalError
from torchparam.experiment import Sink, stat_name

if TYPE_CHECKING:
    from torchparam.experiment import Experiment

#: the recorded quantities watched besides the explorer's statistics
WATCHED = ("reward", "q", "value", "theta", "prob")


class NonFiniteError(NumericalError):
    """A value of the learning state became NaN or infinite; the message names tensor, run and step."""


class FiniteGuard(Sink):
    """Stops the run at the first NaN or infinite reward, Q-value, value, theta, probability or explorer statistic.

    The recorder looks for them while it writes a chunk of steps (:attr:`Recorder.watch`), so the
    check costs one host synchronisation per chunk; the steps after the faulty one are dropped
    (``exp.t`` is set back to just after it). The explorer's other per-run float buffers are
    checked at the same time, with the step of the check.

    Args:
        watch: the recorded quantities to watch (default :data:`WATCHED` plus the explorer's statistics).
    """

    def __init__(self, watch: Sequence[str] | None = None):
        self.watch = None if watch is None else tuple(watch)

    def on_start(self, exp: Experiment) -> None:
        exp.recorder.watch = self.watch if self.watch is not None else \
            (*WATCHED, *(stat_name(tag) for tag in exp.explorer.stats()))

    def on_steps(self, exp: Experiment, t0: int, n: int) -> None:
        chunk = exp.recorder.chunk
        if exp.t // chunk > t0 // chunk or exp.t == exp.steps or exp.recorder.non_finite is not None:
            self.check(exp)

    def check(self, exp: Experiment) -> None:
        """Flush the recorder and raise :class:`NonFiniteError` at the first non-finite value."""
        exp.recorder.flush()
        bad = exp.recorder.non_finite
        if bad is not None:
            exp.t = bad.step + 1  # keep the steps up to and including the faulty one
            raise NonFiniteError(f"non-finite value in {bad.name} of run {bad.run} at step {bad.step}")
        runs = exp.env.runs
        state = {f"explorer.{n}": b for n, b in exp.explorer.named_buffers()
                 if b.is_floating_point() and b.ndim and b.shape[0] == runs}
        if state:
            ok = torch.stack([torch.isfinite(v.reshape(runs, -1)).all(1) for v in state.values()])
            if not bool(ok.all()):
                which, run = (~ok).nonzero()[0].tolist()
                raise NonFiniteError(f"non-finite value in {list(state)[which]} of run {run} at step {exp.t - 1} "
                                     f"(checked every {exp.recorder.chunk} steps; its recorded values were finite)")
