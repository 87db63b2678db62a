"""Former home of the loop: callers move to :mod:`torchparam.experiment` and :mod:`torchparam.app`."""

from torchparam.app import Interrupted, build_experiment, run_experiment, write_failure
from torchparam.experiment import Experiment, transition
from torchparam.guard import NonFiniteError

__all__ = ["Experiment", "Interrupted", "NonFiniteError", "build_experiment", "run_experiment", "transition",
           "write_failure"]
