"""Exploration controllers (``ExplorationModule``s) that decide how much to explore, and learn it."""

from torchparam.explore.base import Decision, Exploration, ExplorationModule, Transition
from torchparam.explore.fixed import FixedExplorer

__all__ = ["Decision", "Exploration", "ExplorationModule", "FixedExplorer", "Transition"]
