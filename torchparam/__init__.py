"""torchparam: reinforcement learning in parameterized action spaces with active exploration."""

from torchparam.agent import ParamActorCritic
from torchparam.envs import EngagementTask
from torchparam.explore import EpsilonExplorer, ExplorationModule, FixedExplorer, KalmanExplorer, MetaExplorer
from torchparam.spaces import ParamAction, ParamActionSpace

__version__ = "0.1.0"


def _register_gymnasium_envs() -> None:
    """Make ``gymnasium.make("torchparam/Platform-v0")`` work after ``import torchparam``."""
    from torchparam.envs.platform import register_platform

    register_platform()


_register_gymnasium_envs()

__all__ = ["EngagementTask", "EpsilonExplorer", "ExplorationModule", "FixedExplorer", "KalmanExplorer",
           "MetaExplorer", "ParamAction", "ParamActionSpace", "ParamActorCritic", "__version__"]
