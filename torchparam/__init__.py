"""torchparam: reinforcement learning in parameterized action spaces with active exploration."""

from torchparam.agent import ParamActorCritic
from torchparam.envs import EngagementTask, register_gymnasium_envs
from torchparam.explore import EpsilonExplorer, ExplorationModule, FixedExplorer, KalmanExplorer, MetaExplorer
from torchparam.spaces import ParamAction, ParamActionSpace

__version__ = "0.1.0"

# gymnasium.make("torchparam/Platform-v0") (and "torchparam/Goal-v0") work after `import torchparam`; Gymnasium
# itself loads only when it is imported (see torchparam.envs.register_gymnasium_envs).
register_gymnasium_envs()

__all__ = ["EngagementTask", "EpsilonExplorer", "ExplorationModule", "FixedExplorer", "KalmanExplorer",
           "MetaExplorer", "ParamAction", "ParamActionSpace", "ParamActorCritic", "__version__"]
