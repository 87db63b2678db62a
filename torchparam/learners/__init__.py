"""Deep learners for multi-state tasks: multi-pass P-DQN on a run axis, replay, targets, exploration.

The core of the second shape (docs/DEEP.md): every module imports only torch and the core's floor
(``checks``, ``errors``, ``spaces``), so a notebook can build and train a learner without Hydra.
"""

from torchparam.learners.exploration import EpsilonOU, OrnsteinUhlenbeck
from torchparam.learners.networks import BatchedLinear, MultiPassQ, ParamActor, clip_per_run_, polyak_update
from torchparam.learners.pdqn import PDQNLearner, evaluate_greedy
from torchparam.learners.replay import Batch, Experience, PrioritizedRunReplay, RunReplay
from torchparam.learners.targets import (
                                         bootstrapped_target,
                                         cacla_direction,
                                         discounted_returns,
                                         invert_gradients,
                                         mixed_target,
                                         n_step_return,
)

__all__ = ["Batch", "BatchedLinear", "EpsilonOU", "Experience", "MultiPassQ", "OrnsteinUhlenbeck", "PDQNLearner",
           "ParamActor", "PrioritizedRunReplay", "RunReplay", "bootstrapped_target", "cacla_direction", "clip_per_run_",
           "discounted_returns", "evaluate_greedy", "invert_gradients", "mixed_target", "n_step_return",
           "polyak_update"]
