"""Exploration controllers (``ExplorationModule``s) that decide how much to explore, and learn it."""

from torchparam.explore.base import Decision, Exploration, ExplorationModule, Transition
from torchparam.explore.epsilon import EpsilonExplorer
from torchparam.explore.epsilon_ou import EpsilonOUExplorer
from torchparam.explore.fixed import FixedExplorer
from torchparam.explore.kalman import KalmanExplorer
from torchparam.explore.meta import MetaExplorer
from torchparam.explore.meta_state import MetaStateExplorer

__all__ = ["Decision", "EpsilonExplorer", "EpsilonOUExplorer", "Exploration", "ExplorationModule", "FixedExplorer",
           "KalmanExplorer", "MetaExplorer", "MetaStateExplorer", "Transition"]
