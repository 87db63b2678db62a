"""How often each run succeeded while it trained, window by window: ``metrics.npz``'s rewards counted.

A greedy curve every 25,000 steps says when a run learned; the training successes say whether it was
still finding them. On Goal the two tell apart a run that never scores from one that scored early, by
chance, and then stopped as its greedy share grew (docs/BENCHMARKS.md, prioritized replay). A success is
a step whose reward is at least ``--success`` (Goal pays 50 for a goal; the default).

    python -m torchparam.run experiment=bench_goal runs=3 hydra.run.dir=outputs/goal
    python examples/training_successes.py outputs/goal --window 10000
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from torchparam.sinks import METRICS


def successes_per_window(reward: np.ndarray, window: int, success: float) -> np.ndarray:
    """``[R, ceil(T / window)]`` counts of steps with ``reward >= success`` in each window of ``reward [R, T]``."""
    if reward.ndim != 2:
        raise ValueError(f"reward must be [runs, steps], got shape {list(reward.shape)}")
    if window < 1:
        raise ValueError(f"--window must be >= 1, got {window}")
    hits = reward >= success
    starts = np.arange(0, hits.shape[1], window)
    return np.add.reduceat(hits, starts, axis=1) if len(starts) else np.zeros((hits.shape[0], 0), dtype=np.int64)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--window", type=int, default=10_000, help="steps per window")
    parser.add_argument("--success", type=float, default=50.0, help="the reward that counts as a success")
    args = parser.parse_args(argv)
    path = args.run_dir / METRICS
    if not path.is_file():
        raise SystemExit(f"{path} does not exist (it is written at the end of a run or when it is interrupted)")
    with np.load(path) as metrics:
        if "reward" not in metrics:
            raise SystemExit(f"{path} has no 'reward' array")
        reward = metrics["reward"]
    counts = successes_per_window(reward, args.window, args.success)
    print(f"{args.run_dir}: {reward.shape[1]} steps of {reward.shape[0]} runs; steps with reward >= {args.success:g} "
          f"per {args.window}-step window")
    for w in range(counts.shape[1]):
        start = w * args.window
        print(f"{start:>9}: " + ", ".join(str(int(c)) for c in counts[:, w]))


if __name__ == "__main__":
    main()
