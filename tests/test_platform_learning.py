"""The learning result on Platform (slow): the deep actor-critic with meta and state-specific meta exploration.

The full curves (60,000 steps, 5 seeds, meta_state vs meta vs epsilon vs fixed) are in docs/PLATFORM.md;
these tests train the same experiments for shorter budgets and assert the levels reached there (an
untrained agent returns 0.14). About 4 and 9 minutes on one core.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def load_training_script():
    spec = importlib.util.spec_from_file_location("train_platform", ROOT / "examples" / "train_platform.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_meta_actor_critic_learns_platform_beyond_the_first_enemy():
    # docs/PLATFORM.md: 0.63 +- 0.18 at 20,000 steps, every seed above 0.4
    torch.set_num_threads(1)
    result = load_training_script().train("meta", seeds=5, steps=20_000, eval_every=10_000, eval_episodes=20, seed=0,
                                          overrides=[])
    start, final = result["curve"][:, 0], result["curve"][:, -1]
    assert np.allclose(start, start[0], atol=0.01) and start.mean() < 0.2  # untrained: runs into the first enemy
    assert final.mean() >= 0.45, final  # every seed hops the first enemy; the better ones cross the first gap
    assert (final > start + 0.1).all(), final


@pytest.mark.slow
def test_state_specific_meta_exploration_finishes_the_course():
    # docs/PLATFORM.md: meta_state crosses the second gap where meta stalls at 0.775
    torch.set_num_threads(1)
    result = load_training_script().train("meta_state", seeds=5, steps=40_000, eval_every=5_000, eval_episodes=20,
                                          seed=0, overrides=[])
    curve = result["curve"]
    assert curve[:, -1].mean() >= 0.6, curve[:, -1]
    assert curve.max() >= 0.9, curve.max(1)  # some seed plays whole courses greedily
