"""Bad input, numerical failures and interrupts stop cleanly and keep what was computed."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*overrides, env=None):
    return subprocess.run([sys.executable, "-m", "torchparam.run", *overrides], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, env=env)


@pytest.mark.parametrize("override, message", [
    ("env.switch_period=fast", "env.switch_period"),
    ("env.switch_period=0", "env.switch_period must be a positive integer, got 0"),
    ("runs=0", "runs must be a positive integer, got 0"),
    ("explorer=nosuch", "explorer/nosuch"),
    ("experiment=bench_gaol", "experiment=bench_gaol names no recipe in conf/experiment/; expected one of ["),
    ("explorer.sigmaa=3", "explorer.sigmaa"),
    ("agent.gamma=2", "agent.gamma must be a finite number in [0, 1], got 2.0"),
    ("env.schedule=[[0,a9,0]]", "outside the task's 6 actions"),
    ("evaluate.keep_best=true", "evaluate.keep_best=true: EngagementTask never ends an episode, so there is no "
                                "greedy return to evaluate"),
])
def test_bad_override_fails_naming_the_key_without_traceback(tmp_path, override, message):
    res = run_cli(override, f"hydra.run.dir={tmp_path}")
    assert res.returncode != 0
    assert message in res.stderr
    assert "Traceback" not in res.stderr
    if override.startswith("experiment="):  # refused before anything ran
        assert res.returncode == 2 and not (tmp_path / "summary.json").exists()
        assert (tmp_path / "error.txt").read_text().startswith("ConfigError: experiment=bench_gaol names no recipe")


def test_full_error_shows_the_traceback(tmp_path):
    res = run_cli("runs=0", f"hydra.run.dir={tmp_path}", env={**os.environ, "HYDRA_FULL_ERROR": "1"})
    assert res.returncode != 0 and "Traceback" in res.stderr and "runs must be a positive integer, got 0" in res.stderr


def test_non_finite_values_stop_the_run_naming_tensor_run_and_step_and_keep_artifacts(tmp_path):
    # a learning rate this large drives Q to infinity within a few steps
    res = run_cli("agent.alpha_q=1e30", "runs=2", "steps=500", f"hydra.run.dir={tmp_path}")
    assert res.returncode == 3, res.stderr
    assert "non-finite value in q of run" in res.stderr and "at step" in res.stderr
    step = int(res.stderr.split("at step ")[1].split(";")[0].split()[0])
    run = int(res.stderr.split("of run ")[1].split()[0])
    d = np.load(tmp_path / "metrics.npz")
    assert d["q"].shape[1] == step + 1 and not np.isfinite(d["q"][run, step]).all()
    assert np.isfinite(d["q"][:run, step]).all()  # the first run with a non-finite value at that step is named
    assert np.isfinite(d["q"][:, :step]).all()
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "failed" and s["steps_done"] == step + 1
    assert (tmp_path / "checkpoint.pt").is_file() and list((tmp_path / "tb").glob("events.*"))
    assert (tmp_path / "error.txt").read_text().startswith("NonFiniteError: non-finite value in q")


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 128 + 15),
                                       pytest.param(signal.SIGINT, 128 + 2, marks=pytest.mark.slow)])  # same path
def test_interrupt_saves_everything_and_prints_the_resume_command(tmp_path, sig, code):
    proc = subprocess.Popen([sys.executable, "-m", "torchparam.run", "runs=2", "steps=200000", "checkpoint_every=200",
                             "figure=false", f"hydra.run.dir={tmp_path}"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (tmp_path / "checkpoint.pt").exists() and time.time() < deadline:
        time.sleep(0.1)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert f"to continue: python -m torchparam.run resume={tmp_path} steps=200000" in err
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "interrupted"
    from torchparam.checkpoint import load_checkpoint

    done = load_checkpoint(tmp_path / "checkpoint.pt")["t"]
    assert done == s["steps_done"] and np.load(tmp_path / "metrics.npz")["reward"].shape == (2, done)
    assert f"to stop here with the final evaluation and summary: python -m torchparam.run resume={tmp_path} " \
           f"steps={done}" in err
    res = run_cli(f"resume={tmp_path}", f"steps={done + 20}")
    assert res.returncode == 0, res.stderr
    assert np.load(tmp_path / "metrics.npz")["reward"].shape == (2, done + 20)
