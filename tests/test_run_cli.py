"""The command line end to end: artifacts, TensorBoard scalars, and an independent re-computation."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from torchparam.app import code_version

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*overrides, cwd=ROOT, env=None):
    cmd = [sys.executable, "-m", "torchparam.run", *overrides]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def recompute_engagement(d, e0=5.0, sigma_star=10.0, reward="paper"):
    """An independent re-implementation of the task from the recorded actions and parameters."""
    runs, steps = d["action"].shape
    e = np.full(runs, e0)
    eng, rew = np.zeros((runs, steps)), np.zeros((runs, steps))
    for t in range(steps):
        h = 2.0 * (np.exp(-((d["param"][:, t] - d["optimal_param"][t]) ** 2) / (2 * sigma_star**2)) - 0.5)
        hit = d["action"][:, t] == d["optimal_action"][t]
        new = np.where(hit, np.where(h >= 0, e + 0.1 * (10 - e) * h, e + 0.05 * e * h), e - 0.05 * e)
        rew[:, t] = 0.3 * new + 0.7 * (new - e) if reward == "paper" else 0.3 * (new - 5) / 5 + 1.4 * (new - e)
        eng[:, t], e = new, new
    return eng, rew


@pytest.fixture(scope="module")
def fig1a_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    res = run_cli("explorer=fixed", "explorer.sigma=20", "explorer.beta=4", "runs=10", "steps=600", "seed=1",
                  "env.schedule=[[0,a6,-20],[200,a2,-20]]", f"hydra.run.dir={out}")
    assert res.returncode == 0, res.stderr
    assert f"outputs in {out}" in res.stdout
    return out


def test_cli_writes_every_artifact(fig1a_run):
    for name in ("metrics.npz", "summary.json", "figures/run.png", ".hydra/config.yaml", ".hydra/overrides.yaml"):
        assert (fig1a_run / name).is_file(), name
    assert list((fig1a_run / "tb").glob("events.out.tfevents.*"))


def test_metrics_have_documented_shapes(fig1a_run):
    d = np.load(fig1a_run / "metrics.npz")
    runs, steps, k = 10, 600, 6
    for name in ("engagement", "reward", "action", "param", "beta", "sigma", "td_error", "q_error"):
        assert d[name].shape == (runs, steps), name
    assert d["prob"].shape == (runs, steps, k) and d["theta"].shape == (runs, steps, k)
    assert d["optimal_action"].shape == (steps,) and d["optimal_param"].shape == (steps,)
    assert d["optimal_action"][199] == 5 and d["optimal_action"][200] == 1  # a6 then a2, 0-based
    assert np.allclose(d["prob"].sum(-1), 1.0, atol=1e-5)
    assert np.all(d["sigma"] == 20.0) and np.all(d["beta"] == 4.0)
    assert d["action"].min() >= 0 and d["action"].max() <= 5
    assert np.abs(d["param"]).max() <= 100.0


def test_recorded_engagement_recomputes_from_recorded_actions(fig1a_run):
    d = np.load(fig1a_run / "metrics.npz")
    eng, rew = recompute_engagement(d)
    assert np.abs(eng - d["engagement"]).max() < 1e-4
    assert np.abs(rew - d["reward"]).max() < 1e-4


def test_summary_reports_phases_and_config(fig1a_run):
    s = json.loads((fig1a_run / "summary.json").read_text())
    d = np.load(fig1a_run / "metrics.npz")
    assert s["runs"] == 10 and s["steps_done"] == 600
    assert s["mean_engagement"] == pytest.approx(d["engagement"].mean(), rel=1e-5)
    assert [(p["start"], p["stop"], p["action"]) for p in s["phases"]] == [(0, 200, "a6"), (200, 600, "a2")]
    assert s["phases"][1]["mean_engagement"] == pytest.approx(d["engagement"][:, 200:].mean(), rel=1e-5)
    assert s["config"]["explorer"]["sigma"] == 20.0 and s["config"]["seed"] == 1
    assert s["code"] == code_version()  # the version and commit that ran it


def test_code_version_names_the_commit_of_a_git_checkout_and_null_elsewhere(tmp_path):
    import shutil

    from torchparam import __version__

    assert code_version(tmp_path) == {"version": __version__, "commit": None, "dirty": None}  # not a checkout
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    git = ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], check=True)
    (tmp_path / "a.txt").write_text("1")
    subprocess.run([*git, "add", "a.txt"], check=True)
    subprocess.run([*git, "commit", "-qm", "a"], check=True)
    head = subprocess.run([*git, "rev-parse", "HEAD"], check=True, capture_output=True, text=True).stdout.strip()
    (tmp_path / "untracked.txt").write_text("x")  # untracked files do not make a checkout dirty
    assert code_version(tmp_path) == {"version": __version__, "commit": head, "dirty": False}
    (tmp_path / "a.txt").write_text("2")
    assert code_version(tmp_path)["dirty"] is True
    (tmp_path / ".venv").mkdir()  # an installed copy inside a checkout: none of its files tracked
    assert code_version(tmp_path / ".venv")["commit"] is None


def test_tensorboard_scalars_are_per_step_means_over_runs(fig1a_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(fig1a_run / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    expected = {"env/engagement", "env/reward", "explore/beta", "explore/sigma", "agent/theta/a2", "agent/prob/a6"}
    assert expected <= tags
    d = np.load(fig1a_run / "metrics.npz")
    events = acc.Scalars("env/engagement")
    assert [e.step for e in events] == list(range(600))
    assert np.allclose([e.value for e in events], d["engagement"].mean(0), atol=1e-5)
    assert {"config/text_summary", "custom_scalars__config__"} <= set(acc.Tags()["tensors"])
    assert acc.Tags()["images"] == ["figures/run"]


def test_switch_period_override_moves_the_switches(tmp_path):
    res = run_cli("env.switch_period=50", "runs=2", "steps=120", "figure=false", f"hydra.run.dir={tmp_path}")
    assert res.returncode == 0, res.stderr
    d = np.load(tmp_path / "metrics.npz")
    assert d["optimal_action"].tolist() == [1] * 50 + [5] * 50 + [1] * 20


def test_same_seed_same_metrics_different_seed_different(tmp_path):
    outs = []
    for i, seed in enumerate((3, 3, 4)):
        res = run_cli(f"seed={seed}", "runs=2", "steps=100", "figure=false", f"hydra.run.dir={tmp_path / str(i)}")
        assert res.returncode == 0, res.stderr
        outs.append(np.load(tmp_path / str(i) / "metrics.npz"))
    assert all(np.array_equal(outs[0][k], outs[1][k], equal_nan=True) for k in outs[0].files)
    assert not np.array_equal(outs[0]["param"], outs[2]["param"])


def test_configs_are_found_after_a_plain_non_editable_install(tmp_path):
    target = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                          "--target", str(target), str(ROOT)], capture_output=True, text=True, timeout=300)
    assert pip.returncode == 0, pip.stderr
    assert (target / "torchparam" / "conf" / "config.yaml").is_file()
    env = {**os.environ, "PYTHONPATH": str(target)}
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    res = run_cli("runs=2", "steps=30", "figure=false", f"hydra.run.dir={tmp_path / 'out'}", cwd=elsewhere, env=env)
    assert res.returncode == 0, res.stderr
    probe = subprocess.run([sys.executable, "-c", "import torchparam.run as r; print(r.__file__, r.config_path())"],
                           cwd=elsewhere, env=env, capture_output=True, text=True)
    assert str(target) in probe.stdout and "pkg://torchparam.conf" in probe.stdout
    assert (tmp_path / "out" / "metrics.npz").is_file()
