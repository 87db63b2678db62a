"""Adaptation end to end: meta re-opens exploration after every switch; Kalman widths move; records are exact."""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from torchparam.app import build_experiment
from torchparam.config import register_configs

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "conf")


def run_cli(*overrides):
    # one intra-op thread: with R = 10 the tensors are tiny, and on a busy machine a thread pool makes
    # every op wait (the results do not depend on it)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torchparam.run", *overrides]
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)


@pytest.fixture
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def run_in_process(*overrides):
    """Compose the configs like the CLI does and step the experiment here (no artifacts)."""
    register_configs()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=list(overrides))
    exp = build_experiment(cfg)
    while exp.t < exp.steps:
        exp.step()
    return exp.recorder.arrays(exp.t)


def sigma_check(arrays, window=200, before=50):
    """Per switch: (peak of the mean sigma over runs within ``window`` / its mean over the ``before``
    steps before the switch, mean over the phase's last ``window`` steps / that peak)."""
    sigma = arrays["sigma"].mean(0)
    opt = arrays["optimal_action"]
    switches = [t for t in range(1, len(opt)) if opt[t] != opt[t - 1]]
    bounds = [*switches, len(sigma)]
    out = []
    for s, stop in zip(bounds[:-1], bounds[1:]):
        peak = sigma[s:s + window].max()
        out.append((peak / sigma[s - before:s].mean(), sigma[stop - window:stop].mean() / peak))
    return switches, out


def recompute_engagement(d):
    """The paper's task replayed from the recorded actions and parameters (continuous parameters)."""
    runs, steps = d["action"].shape
    e, eng = np.full(runs, 5.0), np.zeros((runs, steps))
    for t in range(steps):
        h = 2.0 * (np.exp(-((np.clip(d["param"][:, t], -100, 100) - d["optimal_param"][t]) ** 2) / 200.0) - 0.5)
        hit = d["action"][:, t] == d["optimal_action"][t]
        e = np.where(hit, np.where(h >= 0, e + 0.1 * (10 - e) * h, e + 0.05 * e * h), e - 0.05 * e)
        eng[:, t] = e
    return eng


def recompute_meta(d, tau1, tau2, mu, b0, g, sigma_max, sigma_zero):
    """r_bar, r_bbar, m (integrated) from the recorded rewards, and the beta, sigma each step used."""
    rs = rl = m = 0.0
    runs, steps = d["reward"].shape
    out = {k: np.zeros((runs, steps)) for k in ("r_short", "r_long", "m", "beta", "sigma")}
    for t in range(steps):
        out["beta"][:, t] = np.maximum(0.0, m + b0)
        out["sigma"][:, t] = np.maximum(0.1, sigma_max / (1 + (sigma_max / sigma_zero - 1) * np.exp(g * m)))
        rs = rs + (d["reward"][:, t] - rs) / tau1
        rl = rl + (rs - rl) / tau2
        m = m + mu * (rs - rl)
        out["r_short"][:, t], out["r_long"][:, t], out["m"][:, t] = rs, rl, m
    return out


@pytest.mark.slow
def test_design_card_command_meta_reopens_exploration_after_every_switch(tmp_path):
    """``python -m torchparam.run explorer=meta env.switch_period=1000`` exactly as written (10 runs, 4000 steps)."""
    res = run_cli("explorer=meta", "env.switch_period=1000", f"hydra.run.dir={tmp_path}")
    assert res.returncode == 0, res.stderr
    d = np.load(tmp_path / "metrics.npz")
    assert d["sigma"].shape == (10, 4000)
    switches, checks = sigma_check(d)
    assert switches == [1000, 2000, 3000]
    for s, (rise, fall) in zip(switches, checks):
        assert rise >= 1.5, f"mean sigma after the switch at {s} peaks at only {rise:.2f} x its level before"
        assert fall <= 0.5, f"mean sigma does not come back down after the switch at {s} ({fall:.2f} x peak)"
    # engagement re-converges near 10 (Figure 1D): the mean over runs of each later phase's last 200
    # steps, averaged over phases 2-4, is >= 8 (in 29 of 30 groups of 10 seeds in a 300-seed simulation;
    # a run whose other action's theta was pushed far away can stay collapsed, costing 1 per run)
    ends = [d["engagement"][:, stop - 200:stop].mean() for stop in (1000, 2000, 3000, 4000)]
    assert np.mean(ends[1:]) >= 8.0, ends
    # recorded trajectories are exact: the task and the meta-learner replay from what was recorded
    assert np.abs(recompute_engagement(d) - d["engagement"]).max() < 1e-4
    meta = recompute_meta(d, tau1=3.0, tau2=10.0, mu=0.2, b0=5.0, g=3.0, sigma_max=20.0, sigma_zero=19.8)
    for key in ("r_short", "r_long", "m"):
        assert np.allclose(meta[key], d[f"meta_{key}"], rtol=1e-4, atol=1e-4), key
    assert np.allclose(meta["beta"], d["beta"], rtol=1e-4, atol=1e-4)
    assert np.allclose(meta["sigma"], d["sigma"], rtol=1e-3, atol=1e-3)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    assert {"explore/beta", "explore/sigma", "meta/r_short", "meta/r_long", "meta/m"} <= set(acc.Tags()["scalars"])


def test_meta_defaults_reopen_exploration_after_a_switch_fast(one_thread):
    """The reduced check: one switch (2000 steps, 10 runs), and the code's G (sigma_zero 1) as a control."""
    d = run_in_process("explorer=meta", "steps=2000")
    switches, checks = sigma_check(d)
    assert switches == [1000]
    (rise, fall), = checks
    assert rise >= 1.5 and fall <= 0.5, (rise, fall)
    assert d["engagement"][:, 1800:].mean() >= 6.0
    assert d["meta_m"].shape == (10, 2000) and d["meta_r_short"].shape == (10, 2000)
    # the discriminating control: with G(0) = 1 (the code's G) and the paper's reward m stays >= 0,
    # so sigma can never exceed 1 and the engagement collapses
    control = run_in_process("explorer=meta", "steps=2000", "explorer.sigma_zero=1.0")
    assert control["sigma"].max() <= 1.0 + 1e-6 and control["engagement"][:, 1800:].mean() < 1.0
    assert (control["meta_m"] >= -1e-6).all()


def test_cli_kalman_records_filter_and_per_action_widths(tmp_path):
    res = run_cli("explorer=kalman", "env.switch_period=400", "runs=3", "steps=800", f"hydra.run.dir={tmp_path}")
    assert res.returncode == 0, res.stderr
    d = np.load(tmp_path / "metrics.npz")
    for key in ("ktd_q", "ktd_cov_diag", "ktd_sigma"):
        assert d[key].shape == (3, 800, 6), key
    assert (d["ktd_cov_diag"] > 0).all()
    widths = d["ktd_sigma"]
    moved = widths.max(1) - widths.min(1)  # [runs, K]: how far each action's width moved over the run
    assert (moved.max(1) > 2.0).all(), moved  # in every run some action's width moved by more than 2
    assert (widths.std(2) > 0).mean() > 0.9  # the actions' widths differ from each other
    # the executed width is G of the executed action's predicted variance: P_aa (1 + eta) of the step before
    runs = np.arange(3)
    for t in range(1, 800):
        a = d["action"][:, t]
        p = d["ktd_cov_diag"][runs, t - 1, a] * 1.005
        want = np.maximum(0.1, 20.0 / (1.0 + 19.0 * np.exp(-650.0 * p)))
        assert np.allclose(d["sigma"][:, t], want, rtol=1e-4, atol=1e-4), t
    assert np.abs(recompute_engagement(d) - d["engagement"]).max() < 1e-4
    assert math.isclose(float(d["beta"][0, 0]), 50.0)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"explore/beta", "explore/sigma", "ktd/q/a1", "ktd/q/a6", "ktd/cov_diag/a1", "ktd/cov_diag/a6",
            "ktd/sigma/a2"} <= tags
    events = acc.Scalars("ktd/cov_diag/a6")
    assert len(events) == 800 and events[10].value == pytest.approx(d["ktd_cov_diag"][:, 10, 5].mean(), rel=1e-5)
