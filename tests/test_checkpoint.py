"""Checkpoints: atomic writes and a resume that continues bit for bit."""

import json
import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import torchparam.run  # noqa: F401  (registers the schemas and resolvers)
from torchparam import checkpoint
from torchparam.errors import CheckpointError, ConfigError, OutputError
from torchparam.recorder import Recorder, save_npz

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*overrides):
    return subprocess.run([sys.executable, "-m", "torchparam.run", *overrides], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)


def tb_steps(run_dir, tag):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    return [e.step for e in acc.Scalars(tag)]


# meta with keep=mean: in-process in test_restore_from_checkpoint_and_metrics_continues_bit_for_bit; here slow
@pytest.mark.parametrize("explorer,keep", [("fixed", "all"), pytest.param("meta", "mean", marks=pytest.mark.slow)])
def test_resume_continues_identically(tmp_path, explorer, keep):
    common = [f"explorer={explorer}", "runs=3", "seed=5", "figure=false", "env.switch_period=150",
              f"metrics.keep={keep}"]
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


def test_resume_of_a_finished_run_needs_more_steps_than_done(tmp_path):
    assert run_cli("runs=1", "steps=50", "figure=false", f"hydra.run.dir={tmp_path}").returncode == 0
    res = run_cli(f"resume={tmp_path}", "steps=50")
    assert res.returncode == 2
    assert "resume: the run already finished at step 50; steps must exceed it, got steps=50" in res.stderr


def test_resume_from_a_directory_without_checkpoint_names_the_file(tmp_path):
    res = run_cli(f"resume={tmp_path}", "steps=50")
    assert res.returncode == 2 and f"no checkpoint at {tmp_path / 'checkpoint.pt'}" in res.stderr
    res = run_cli(f"resume={tmp_path / 'nothing'}", "steps=50")
    assert res.returncode == 2 and "no such run directory" in res.stderr and not (tmp_path / "nothing").exists()


class _Exp:
    """The least an experiment needs to be checkpointed."""

    def __init__(self, value):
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
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]  # no temporary file left


def test_a_checkpoint_that_cannot_be_written_names_the_file(tmp_path):
    path = tmp_path / "gone" / "checkpoint.pt"
    with pytest.raises(OutputError, match=f"cannot write {path}"):
        checkpoint.save_checkpoint(path, _Exp(1.0), "a: 1", 1)


def test_a_checkpoint_holds_the_state_but_not_the_trajectories(tmp_path):
    exp = _Exp(1.0)
    checkpoint.save_checkpoint(tmp_path / "checkpoint.pt", exp, "a: 1", 1)
    state = checkpoint.load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["format"] == 2  # written out: a trajectory added to checkpoint.KEYS must fail here
    assert set(state) == {"format", "t", "config", "tb_written", "agent", "explorer", "env", "obs", "generator",
                          "recorder", "path"}
    assert state["recorder"] == {"keep": "all", "names": ["x"], "shared": []}


def compose_config(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=["runs=3", "seed=3", "env.switch_period=30", *overrides])


def build(steps, *overrides):
    from torchparam.app import build_experiment

    return build_experiment(compose_config(f"steps={steps}", *overrides))


def advance(exp, upto):
    while exp.t < upto:
        exp.step()
    return exp


def save_run(exp, run_dir):
    """What the app does at a checkpoint: metrics.npz first, then checkpoint.pt."""
    save_npz(run_dir / "metrics.npz", {**exp.recorder.arrays(exp.t), **exp.per_run})
    checkpoint.save_checkpoint(run_dir / "checkpoint.pt", exp, "steps: 1", exp.t)


def assert_same(a, b):
    x, y = a.recorder.arrays(), b.recorder.arrays()
    assert list(x) == list(y)
    for name in x:
        assert x[name].dtype == y[name].dtype and np.array_equal(x[name], y[name], equal_nan=True), name
    for group in ("agent", "explorer"):
        sa, sb = getattr(a, group).state_dict(), getattr(b, group).state_dict()
        for k, v in sa.items():
            assert torch.equal(v, sb[k]), (group, k)
    for k, v in a.env.state_dict().items():
        assert torch.equal(v, b.env.state_dict()[k]), ("env", k)
    assert torch.equal(a.generator.get_state(), b.generator.get_state()) and torch.equal(a.obs, b.obs)


@pytest.mark.parametrize("explorer, keep, extra", [
    ("fixed", "all", ["+sweep.explorer.sigma=[5,19]"]),  # sweep_* [R] arrays beside the buffers
    ("meta", "mean", []),
    ("kalman", "all", []),
])
def test_restore_from_checkpoint_and_metrics_continues_bit_for_bit(tmp_path, explorer, keep, extra):
    overrides = [f"explorer={explorer}", f"metrics.keep={keep}", *extra]
    whole = advance(build(90, *overrides), 90)
    save_run(advance(build(45, *overrides), 45), tmp_path)  # mid-chunk, mid-phase
    resumed = build(90, *overrides)
    checkpoint.restore(resumed, checkpoint.load_checkpoint(tmp_path / "checkpoint.pt"), tmp_path / "metrics.npz")
    assert resumed.t == 45
    assert_same(whole, advance(resumed, 90))


def test_a_checkpoint_resumes_from_its_own_step_beside_a_metrics_file_of_a_later_step(tmp_path):
    whole = advance(build(90, "metrics.keep=mean"), 90)
    part = advance(build(90, "metrics.keep=mean"), 40)
    checkpoint.save_checkpoint(tmp_path / "checkpoint.pt", part, "steps: 1", part.t)
    advance(part, 70)
    save_npz(tmp_path / "metrics.npz", part.recorder.arrays(part.t))  # written after the checkpoint, by a later step
    resumed = build(90, "metrics.keep=mean")
    checkpoint.restore(resumed, checkpoint.load_checkpoint(tmp_path / "checkpoint.pt"))  # metrics.npz beside it
    assert resumed.t == 40
    assert_same(whole, advance(resumed, 90))


def test_a_metrics_file_with_fewer_steps_than_the_checkpoint_is_refused(tmp_path):
    exp = advance(build(40), 20)
    save_npz(tmp_path / "metrics.npz", exp.recorder.arrays(exp.t))
    advance(exp, 30)
    checkpoint.save_checkpoint(tmp_path / "checkpoint.pt", exp, "steps: 1", exp.t)
    state = checkpoint.load_checkpoint(tmp_path / "checkpoint.pt")
    with pytest.raises(CheckpointError, match=f"{tmp_path / 'metrics.npz'} holds 20 steps of .*, the checkpoint "
                                              "needs 30"):
        checkpoint.restore(build(40), state)
    (tmp_path / "metrics.npz").unlink()
    with pytest.raises(CheckpointError, match=f"at step 30 reads its trajectories from {tmp_path / 'metrics.npz'}, "
                                              "which is missing"):
        checkpoint.restore(build(40), state)


def good_checkpoint(tmp_path):
    path = tmp_path / "checkpoint.pt"
    checkpoint.save_checkpoint(path, _Exp(1.0), "a: 1", 1)
    return path


def test_loading_a_checkpoint_never_runs_code_it_holds(tmp_path):
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)

    state = torch.load(good_checkpoint(tmp_path), weights_only=True)
    for path, write in ((tmp_path / "torch.pt", lambda f: torch.save({**state, "env": Payload()}, f)),
                        (tmp_path / "pickle.pt", lambda f: pickle.dump({**state, "env": Payload()}, f, protocol=2))):
        with open(path, "wb") as f:
            write(f)
        with pytest.raises(CheckpointError, match=f"refused to load {path}: it holds objects other than tensors"):
            checkpoint.load_checkpoint(path)
        assert not marker.exists()


def test_unreadable_checkpoints_are_refused_naming_the_file(tmp_path):
    good = good_checkpoint(tmp_path)
    data = good.read_bytes()
    cases = {
        "missing.pt": (None, "no checkpoint at"),
        "empty.pt": (b"", "is empty"),
        "truncated.pt": (data[:len(data) // 2], "is not a readable checkpoint"),
        "corrupt.pt": (bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)),
                       "is not a readable checkpoint"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / name
        if content is not None:
            path.write_bytes(content)
        with pytest.raises(CheckpointError, match=f"{path}.*{message}|{message}.*{path}"):
            checkpoint.load_checkpoint(path)
    with pytest.raises(CheckpointError, match=f"checkpoint file {tmp_path} is a folder, expected a file"):
        checkpoint.load_checkpoint(tmp_path)
    with pytest.raises(CheckpointError, match=f"{good} is a file, expected the run folder"):
        checkpoint.load_checkpoint(good / "checkpoint.pt")  # resume=RUN_DIR/checkpoint.pt instead of resume=RUN_DIR


@pytest.mark.parametrize("change, message", [
    (lambda s: {**s, "format": 1}, "is a checkpoint of format 1, this torchparam reads format 2"),
    (lambda s: {k: v for k, v in s.items() if k not in ("generator", "recorder")},
     r"lacks the keys \['generator', 'recorder'\]"),
    (lambda s: [s], "holds a list, expected a checkpoint"),
])
def test_checkpoints_of_another_format_or_with_missing_keys_are_refused(tmp_path, change, message):
    state = torch.load(good_checkpoint(tmp_path), weights_only=True)
    path = tmp_path / "other.pt"
    torch.save(change(state), path)
    with pytest.raises(CheckpointError, match=f"resume: {path} {message}"):
        checkpoint.load_checkpoint(path)


def saved_state(tmp_path, *overrides):
    return {"config": OmegaConf.to_yaml(compose_config("steps=40", *overrides), resolve=True), "t": 40,
            "path": str(tmp_path / "checkpoint.pt")}


def test_resume_config_takes_the_resumable_keys_from_the_call_and_the_rest_from_the_checkpoint(tmp_path):
    state = saved_state(tmp_path, "explorer=meta", "runs=5", "checkpoint_every=20")
    overrides = ["steps=90", "checkpoint_every=30", "progress=false", f"resume={tmp_path}", "hydra.run.dir=x",
                 "runs=5"]  # repeating a checkpointed value is no change
    cfg = checkpoint.resume_config(compose_config(*overrides[:-2], "runs=5"), state, overrides)
    assert (cfg.steps, cfg.checkpoint_every, cfg.progress, cfg.resume) == (90, 30, False, str(tmp_path))
    assert cfg.runs == 5 and cfg.explorer._target_.endswith("MetaExplorer")
    # the call's own config has runs=3 and the default explorer: both come from the checkpoint
    plain = checkpoint.resume_config(compose_config(*overrides[:-2]), state, overrides[:-1])
    assert plain.runs == 5 and plain.explorer._target_.endswith("MetaExplorer") and plain.steps == 90


@pytest.mark.parametrize("overrides, keys", [
    (["explorer=meta", "runs=7"], "['explorer', 'runs']"),
    (["+sweep.explorer.sigma=[1]"], "['sweep.explorer.sigma']"),
    (["experiment=tcds_meta"], "['experiment']"),
    (["~metrics.drop", "seed=4"], "['metrics.drop', 'seed']"),
])
def test_resume_config_refuses_overrides_that_change_the_checkpointed_run(tmp_path, overrides, keys):
    cfg = compose_config("steps=90", *(o for o in overrides if not o.startswith("~")))
    with pytest.raises(ConfigError, match=rf"resume: {re.escape(keys)} cannot change on a resume: it "
                                          r"continues the checkpointed run.*start a new run without resume="):
        checkpoint.resume_config(cfg, saved_state(tmp_path), ["steps=90", *overrides])


def test_resume_needs_at_least_the_steps_the_checkpoint_holds(tmp_path):
    with pytest.raises(ConfigError, match=r"resume: steps must be at least the 40 steps already done \(steps=40 "
                                          r"finishes an interrupted run: its final evaluation and summary\), "
                                          r"got steps=39"):
        checkpoint.resume_config(compose_config("steps=39"), saved_state(tmp_path), ["steps=39"])
    with pytest.raises(ConfigError, match="resume: the run already finished at step 40"):
        checkpoint.resume_config(compose_config("steps=40"), saved_state(tmp_path), ["steps=40"], ended="ok")
    with pytest.raises(ConfigError, match=r"resume: the run failed at step 40 \(see error.txt\); steps=40 would "
                                          "only evaluate its failed state"):
        checkpoint.resume_config(compose_config("steps=40"), saved_state(tmp_path), ["steps=40"], ended="failed")
    for ended in ("interrupted", None):
        cfg = checkpoint.resume_config(compose_config("steps=40"), saved_state(tmp_path), ["steps=40"], ended=ended)
        assert cfg.steps == 40
