"""Atomic save and exact resume of an experiment: modules, buffers, environment, generator, metrics."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

CHECKPOINT = "checkpoint.pt"


def save_checkpoint(path: Path, exp: Any, config_yaml: str, tb_written: int) -> None:
    """Write everything needed to continue ``exp`` bit for bit, atomically.

    The file is written to a temporary name and moved over the old one with ``os.replace``, so a
    kill during the write leaves the previous checkpoint loadable.

    Args:
        path: the checkpoint file.
        exp: a :class:`torchparam.loop.Experiment`.
        config_yaml: the composed config, so ``resume=RUN_DIR`` can rebuild the same experiment.
        tb_written: the first step not yet written to TensorBoard.
    """
    path = Path(path)
    state = {
        "format": 1,
        "t": exp.t,
        "config": config_yaml,
        "tb_written": tb_written,
        "agent": exp.agent.state_dict(),
        "explorer": exp.explorer.state_dict(),
        "env": exp.env.state_dict(),
        "obs": exp.obs,
        "generator": exp.generator.get_state(),
        # views at the end (they then hold just the steps done); copies before it, which hold no unfilled tail
        "metrics": exp.recorder.arrays_torch(exp.t, copy=exp.t < exp.recorder.steps),
        "shared": sorted(exp.recorder.shared),
    }
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises:
        FileNotFoundError: naming the file when there is none.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"resume: no checkpoint at {path} (runs write one at the end, on interrupt and "
                                f"every checkpoint_every steps)")
    return torch.load(path, map_location="cpu", weights_only=False)


def restore(exp: Any, state: dict[str, Any]) -> None:
    """Put a freshly built experiment into the checkpointed state (its capacity may be larger)."""
    exp.agent.load_state_dict(state["agent"])
    exp.explorer.load_state_dict(state["explorer"])
    exp.env.load_state_dict(state["env"])
    exp.obs = state["obs"].to(exp.obs.device)
    exp.generator.set_state(state["generator"])
    exp.recorder.load(state["metrics"], set(state["shared"]))
    exp.t = int(state["t"])
