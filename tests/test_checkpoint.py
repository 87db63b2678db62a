"""Checkpoints: atomic writes and a resume that continues bit for bit."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchparam import checkpoint

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*overrides):
    return subprocess.run([sys.executable, "-m", "torchparam.run", *overrides], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)


def tb_steps(run_dir, tag):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    return [e.step for e in acc.Scalars(tag)]


@pytest.mark.parametrize("explorer,keep", [("fixed", "all"), ("meta", "mean")])
def test_resume_continues_identically(tmp_path, explorer, keep):
    common = [f"explorer={explorer}", "runs=3", "seed=5", "figure=false", "env.switch_period=150", f"metrics.keep={keep}"]
    whole, part = tmp_path / "whole", tmp_path / "part"
    assert run_cli(*common, "steps=400", f"hydra.run.dir={whole}").returncode == 0
    first = run_cli(*common, "steps=200", "checkpoint_every=100", f"hydra.run.dir={part}")
    assert first.returncode == 0, first.stderr
    assert checkpoint.load_checkpoint(part / "checkpoint.pt")["t"] == 200
    second = run_cli(f"resume={part}", "steps=400")  # a fresh process
    assert second.returncode == 0, second.stderr
    a, b = np.load(whole / "metrics.npz"), np.load(part / "metrics.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        assert np.array_equal(a[k], b[k], equal_nan=True), k
    ca, cb = checkpoint.load_checkpoint(whole / "checkpoint.pt"), checkpoint.load_checkpoint(part / "checkpoint.pt")
    for group in ("agent", "explorer"):
        for k, v in ca[group].items():
            assert torch.equal(v, cb[group][k]), (group, k)
    assert torch.equal(ca["generator"], cb["generator"])
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (whole, part))
    assert sa == sb and len(sa["phases"]) == 3  # the phase sums of keep=mean cross the resume too
    steps = tb_steps(part, "env/engagement")
    assert steps == list(range(400))  # no duplicated or backward steps across the resume
    assert (part / ".hydra" / "config.yaml").is_file() and (part / ".hydra-resume" / "overrides.yaml").is_file()


def test_resume_needs_more_steps_than_done(tmp_path):
    assert run_cli("runs=1", "steps=50", "figure=false", f"hydra.run.dir={tmp_path}").returncode == 0
    res = run_cli(f"resume={tmp_path}", "steps=50")
    assert res.returncode == 2
    assert "resume: steps must exceed the 50 steps already done, got steps=50" in res.stderr


def test_resume_from_a_directory_without_checkpoint_names_the_file(tmp_path):
    res = run_cli(f"resume={tmp_path / 'nothing'}", "steps=50")
    assert res.returncode != 0 and "no checkpoint at" in res.stderr


class _Exp:
    """The least an experiment needs to be checkpointed."""

    def __init__(self, value):
        from torchparam.recorder import Recorder

        self.t = 1
        self.agent = torch.nn.Linear(1, 1)
        self.explorer = torch.nn.Module()
        self.env = type("E", (), {"state_dict": lambda self: {"v": torch.tensor(value)}})()
        self.obs = torch.ones(1, 1)
        self.generator = torch.Generator().manual_seed(0)
        self.recorder = Recorder(1, 2)
        self.recorder.record(0, {"x": torch.tensor([value])})


def test_kill_during_checkpoint_write_leaves_previous_checkpoint_loadable(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    checkpoint.save_checkpoint(path, _Exp(1.0), "a: 1", 1)

    def dies_halfway(obj, f, *args, **kwargs):
        f.write(b"partial garbage")
        raise KeyboardInterrupt  # as if killed in the middle of the write

    monkeypatch.setattr(torch, "save", dies_halfway)
    with pytest.raises(KeyboardInterrupt):
        checkpoint.save_checkpoint(path, _Exp(2.0), "a: 2", 1)
    monkeypatch.undo()
    state = checkpoint.load_checkpoint(path)
    assert state["config"] == "a: 1" and state["env"]["v"].item() == 1.0
