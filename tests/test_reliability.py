"""Hostile and careless input: swept values, changed resumes, signals inside a step, NaN clamps, a full disk."""

import json
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

import torchparam.run  # noqa: F401  (registers schemas and resolvers)
from torchparam import sweep
from torchparam.app import Interrupted, build_experiment, run_experiment
from torchparam.envs.engagement import EngagementTask
from torchparam.errors import ConfigError
from torchparam.explore import MetaExplorer

ROOT = Path(__file__).resolve().parents[1]


def compose_config(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=["runs=2", "steps=20", "figure=false", "progress=false", *overrides])


def sigterm_at_step(monkeypatch, env_class, n, times=1):
    """Send SIGTERM ``times`` times inside the ``n``-th call of ``env_class.step`` (undone by ``monkeypatch.undo``).

    ``signal.raise_signal`` runs the handler in this thread before it returns, so a second signal raises there.
    """
    original, calls = env_class.step, {"n": 0}

    def step(self, action, generator=None):
        calls["n"] += 1
        if calls["n"] == n:
            for _ in range(times):
                signal.raise_signal(signal.SIGTERM)
        return original(self, action, generator)

    monkeypatch.setattr(env_class, "step", step)


def cli(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "torchparam.run", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=300, **kwargs)


@pytest.mark.parametrize("overrides, message", [
    (["+sweep.explorer.beta=[-1]"], "sweep.explorer.beta must be a finite number >= 0, got -1"),
    (["+sweep.agent.alpha_q=[-1]"], "sweep.agent.alpha_q must be a finite number >= 0, got -1"),
    (["explorer=epsilon", "+sweep.explorer.eps_start=[5]"],
     "sweep.explorer.eps_start must be a finite number in [0, 1]"),
    (["explorer=meta", "+sweep.explorer.m=[1]"], "sweep.explorer.m: not a per-run hyper-parameter"),
    (["explorer=meta", "+sweep.explorer.tau1=[0]"], "sweep.explorer.tau1 must be a finite number >= 1, got 0"),
    (["+sweep.agent.gamma=[2]"], "sweep.agent.gamma must be a finite number in [0, 1], got 2"),
    (["+sweep.explorer.sigma=[abc]"], "sweep.explorer.sigma must be a finite number > 0, got 'abc'"),
    (["explorer=meta", "+sweep.explorer.sigma_zero=[30]"],
     "sweep: explorer.sigma_zero must lie in (0, explorer.sigma_max = 20.0], got 30.0 in run 0"),
])
def test_swept_values_meet_the_same_checks_as_plain_values(overrides, message):
    with pytest.raises(ConfigError) as info:
        build_experiment(compose_config(*overrides))
    assert message in str(info.value)


def test_a_swept_value_is_checked_against_the_others_not_the_base_value_it_replaces():
    # meta's default sigma_zero (19.8) lies above sigma_max = 0.5, but no run uses it: the grid's do
    exp = build_experiment(compose_config("explorer=meta", "explorer.sigma_max=0.5",
                                          "+sweep.explorer.sigma_zero=[0.05,0.2]"))
    assert exp.explorer.sigma_zero.tolist() == pytest.approx([0.05, 0.05, 0.2, 0.2])
    assert exp.explorer.sigma_max.tolist() == [0.5] * 4
    # the relation still holds run by run: a grid value above the ceiling is refused, naming its run
    with pytest.raises(ConfigError, match=r"sweep: explorer.sigma_zero must lie in \(0, explorer.sigma_max = 0.5\], "
                                          r"got 0.75 in run 2"):
        build_experiment(compose_config("explorer=meta", "explorer.sigma_max=0.5",
                                        "+sweep.explorer.sigma_zero=[0.05,0.75]"))
    # a grid whose first value breaks the relation is refused by the constructor, which names the grid too
    with pytest.raises(ConfigError, match=r"^sweep: explorer.sigma_zero must lie in \(0, explorer.sigma_max = 0.5\], "
                                          r"got 0.75 in run 0 \(built with the grid's first values: "
                                          r"sweep.explorer.sigma_zero = 0.75\)$"):
        build_experiment(compose_config("explorer=meta", "explorer.sigma_max=0.5",
                                        "+sweep.explorer.sigma_zero=[0.75,0.05]"))
    # a base value the grid does not touch is the module's own error, with no word of the sweep
    with pytest.raises(ConfigError, match=r"^explorer.sigma_zero must lie in \(0, explorer.sigma_max = 0.5\]"):
        build_experiment(compose_config("explorer=meta", "explorer.sigma_max=0.5", "+sweep.agent.gamma=[0.9]"))
    # and a bad value later in the grid gets the sweep's name, before anything is built
    with pytest.raises(ConfigError, match=r"sweep.explorer.sigma_zero must be a finite number > 0, got -1"):
        build_experiment(compose_config("explorer=meta", "+sweep.explorer.sigma_zero=[1,-1]"))
    with pytest.raises(ConfigError, match=r"^sweep.explorer.sigma_zero must be a finite number > 0, got -1$"):
        sweep.first_values("explorer", MetaExplorer, sweep.combinations({"explorer.sigma_zero": [1, -1]}))


@pytest.mark.parametrize("explorer", ["fixed", "meta", "kalman", "epsilon", "meta_state"])
def test_a_clamp_that_makes_every_probability_nan_is_refused(explorer):
    with pytest.raises(ConfigError, match=r"explorer.clamp must be null or a number > 0, got -inf"):
        build_experiment(compose_config(f"explorer={explorer}", "explorer.clamp=-inf"))


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_the_fixed_explorer_refuses_a_beta_that_is_not_finite(value):
    with pytest.raises(ConfigError, match=r"explorer.beta must be a finite number >= 0"):
        build_experiment(compose_config(f"explorer.beta={value}"))


@pytest.mark.parametrize("override, message", [
    ("seed=100000000000000000000", "seed must be an integer in [0, "),
    ("runs=100000000000000000000", "runs x steps must be at most 2,147,483,647"),
    ("seed=-1", "seed must be an integer in [0, "),
    # each combination has runs runs of its own: 3 x 1,000 x 1,000,000 passed the check of runs x steps
    ("runs=1000 steps=1000000 +sweep.explorer.sigma=[5,10,19]", "runs x sweep combinations x steps must be at "
                                                                 "most 2,147,483,647 (one int32 index of every "
                                                                 "recorded value), got 1,000 x 3 x 1,000,000"),
    ("metrics.quantiles=[0.5,2]", "metrics.quantiles[1] must be a finite number in [0, 1], got 2"),
])
def test_huge_runs_and_seeds_are_refused_by_name(override, message):
    with pytest.raises(ConfigError) as info:
        build_experiment(compose_config(*override.split()))
    assert message in str(info.value)


def test_a_failed_kalman_filter_names_the_config_key_that_repairs_it(tmp_path):
    with pytest.raises(FloatingPointError, match=r"use on_failure='repair' to add a diagonal jitter instead "
                                                 r"\(explorer.on_failure=repair on the command line\)$"):
        run_experiment(compose_config("explorer=kalman", "explorer.eta=0.5", "agent=pdqn"), tmp_path / "run")


@pytest.mark.parametrize("device", ["cuda:5", "cuda:x"])
def test_a_cuda_device_the_machine_lacks_is_refused_by_name(monkeypatch, device):
    """On a one-GPU machine device=cuda:5 failed later, inside torch ('invalid device ordinal')."""
    import torch

    from torchparam.config import check_run_config

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    with pytest.raises(ConfigError, match=rf"^device must be 'cuda' or 'cuda:N' with N below the 1 CUDA device\(s\) "
                                          rf"this machine has, got '{device}'$"):
        check_run_config(compose_config(f"device={device}"))
    check_run_config(compose_config("device=cuda:0"))


def test_a_sweep_of_an_agent_without_per_run_settings_says_so_and_offers_a_multirun():
    """It listed the agent's per-run hyper-parameters as []."""
    with pytest.raises(ConfigError, match=r"^sweep.agent.lr_actor: PDQNAgent has no per-run hyper-parameters \(its "
                                          r"runs share its settings\); sweep it with a Hydra multirun instead: "
                                          r"-m agent.lr_actor=A,B$"):
        build_experiment(compose_config("agent=pdqn", "explorer=fixed", "+sweep.agent.lr_actor=[0.001,0.0001]"))


def test_the_deep_agent_on_grid_parameters_names_the_setting_not_an_object():
    with pytest.raises(ConfigError, match=r"^PDQNLearner \(agent=pdqn\) needs continuous parameters \(on the paper's "
                                          r"task: env.params=continuous\), got a grid of 41 points$"):
        build_experiment(compose_config("agent=pdqn", "explorer=fixed", "env.params=grid"))


@pytest.mark.parametrize("overrides, message", [
    (["agent=pdqn", "explorer=epsilon_ou"], "explorer.epsilon_episodes=1000: EngagementTask never ends an episode "
     "(each run is one endless episode), so epsilon would stay at explorer.epsilon_initial; set "
     "explorer.epsilon_steps=N for a schedule in steps, or explorer.epsilon_episodes=0"),
    (["explorer=meta", "explorer.signal=episode"], "explorer.signal=episode: EngagementTask never ends an episode"),
    (["explorer=meta", "explorer.choice=epsilon"], "explorer.epsilon_episodes=1000: EngagementTask never"),
    (["env=multi_context", "explorer=meta_state", "explorer.choice=epsilon"],
     "explorer.epsilon_episodes=1000: MultiContextEngagement never ends an episode"),
    (["agent=pdqn", "explorer=fixed", "explorer.sigma=1", "agent.beta=0.5"],
     "agent.beta=0.5: EngagementTask never ends an episode (each run is one endless episode), so no Monte-Carlo"),
    # a schedule that moves in one swept run only
    (["explorer=meta", "explorer.choice=epsilon", "explorer.epsilon_initial=0.01", "explorer.epsilon_final=0.01",
      "+sweep.explorer.epsilon_initial=[0.01,1.0]"], "explorer.epsilon_episodes=1000: EngagementTask never"),
])
def test_what_counts_episodes_is_refused_on_a_task_that_never_ends_one(overrides, message):
    """An epsilon schedule in episodes stayed at epsilon_initial = 1 (every action random) and an episode-reading
    meta explorer never moved, both without a word."""
    with pytest.raises(ConfigError) as info:
        build_experiment(compose_config(*overrides))
    assert message in str(info.value)


@pytest.mark.parametrize("overrides", [
    ["agent=pdqn", "explorer=epsilon_ou", "explorer.epsilon_steps=100"],
    ["agent=pdqn", "explorer=epsilon_ou", "explorer.epsilon_initial=0.1", "explorer.epsilon_final=0.1"],
    ["explorer=meta_state", "explorer.choice=epsilon", "explorer.epsilon_episodes=0"],
    ["env=gym", "agent=pdqn", "explorer=epsilon_ou", "agent.beta=0.5"],
    ["env=gym", "explorer=meta", "explorer.signal=episode"],
])
def test_settings_that_count_episodes_still_build_where_they_can_work(overrides):
    build_experiment(compose_config(*overrides)).recorder.close()


def test_keep_best_without_a_curve_is_refused_on_a_task_with_episodes(tmp_path):
    with pytest.raises(ConfigError, match=r"^evaluate.keep_best chooses among the curve's points: it needs "
                                          r"evaluate.every > 0"):
        run_experiment(compose_config("env=platform", "evaluate.keep_best=true"), tmp_path / "run")


@pytest.mark.parametrize("override", ["evaluate.final_episodes=5", "evaluate.every=10", "evaluate.keep_best=true"])
def test_a_greedy_evaluation_is_refused_on_a_task_that_never_ends_an_episode(tmp_path, override):
    """It played evaluate.max_steps (a million) steps per run and point, then reported NaN."""
    with pytest.raises(ConfigError, match=rf"^{override}: EngagementTask never ends an episode, so there is no "
                                          r"greedy return to evaluate; set evaluate.every=0"):
        run_experiment(compose_config(override), tmp_path / "run")
    assert not (tmp_path / "run" / "summary.json").exists()


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.rglob("*")}


def test_a_refused_resume_leaves_the_run_as_it_was(tmp_path):
    run = tmp_path / "run"
    assert cli("runs=3", "steps=40", "figure=false", f"hydra.run.dir={run}").returncode == 0
    before = snapshot(run)
    errors = []
    for args in (["steps=80", "explorer=meta", "runs=7"], ["steps=40"], ["steps=80", "+sweep.explorer.sigma=[1]"]):
        res = cli(f"resume={run}", *args)
        assert res.returncode == 2, res.stderr
        assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
        errors.append(res.stderr)
    assert "['explorer', 'runs'] cannot change on a resume" in errors[0]
    assert "already finished at step 40" in errors[1]
    assert "cannot change on a resume" in errors[2] and "sweep.explorer.sigma" in errors[2]
    assert snapshot(run) == before and not (run / "error.txt").exists()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["config"]["runs"] == 3


def test_resume_of_a_missing_folder_or_a_file_names_it_and_creates_neither(tmp_path):
    """Only the fresh run directory of the refused call is made (its log says why), never the named path."""
    missing, fresh = tmp_path / "missing", tmp_path / "fresh"
    res = cli(f"resume={missing}", "steps=40", f"hydra.run.dir={fresh}")
    assert res.returncode == 2 and f"resume={missing}: no such run directory" in res.stderr
    assert not missing.exists() and {p.name for p in tmp_path.iterdir()} == {"fresh"}
    assert not list(fresh.glob("*.pt")) and not (fresh / "metrics.npz").exists()  # nothing of a run
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    res = cli(f"resume={a_file}", "steps=40", f"hydra.run.dir={fresh}")
    assert res.returncode == 2 and "expected a run directory" in res.stderr and a_file.read_text() == "x"
    assert {p.name for p in tmp_path.iterdir()} == {"fresh", "file.txt"}


def test_a_signal_inside_a_step_takes_effect_at_the_step_boundary(tmp_path, monkeypatch):
    """The handler only sets a flag: the step it lands in completes, so the resume is bitwise."""
    cfg = compose_config("runs=3", "steps=120", "env.switch_period=50")
    sigterm_at_step(monkeypatch, EngagementTask, 50)  # after this step's action and parameter were drawn
    with pytest.raises(Interrupted) as info:
        run_experiment(cfg, tmp_path / "a")
    monkeypatch.undo()
    assert info.value.step == 50 and info.value.signum == signal.SIGTERM
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["status"] == "interrupted"
    resume = compose_config("runs=3", "steps=120", "env.switch_period=50", f"resume={tmp_path / 'a'}")
    run_experiment(resume, tmp_path / "a", overrides=[f"resume={tmp_path / 'a'}", "steps=120"])
    run_experiment(cfg, tmp_path / "b")
    a, b = np.load(tmp_path / "a" / "metrics.npz"), np.load(tmp_path / "b" / "metrics.npz")
    assert sorted(a) == sorted(b)
    for name in b:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_a_resume_at_the_steps_done_finishes_an_interrupted_run_without_training(tmp_path, monkeypatch):
    """A stopped run plays no final evaluation; ``resume=DIR steps=T`` plays it and writes the summary, once."""
    from torchparam.envs.platform import BatchedPlatform

    args = ["env=platform", "runs=2", "steps=120", "figure=false", "evaluate.final_episodes=3"]
    sigterm_at_step(monkeypatch, BatchedPlatform, 40)
    with pytest.raises(Interrupted) as info:
        run_experiment(compose_config(*args), tmp_path)
    monkeypatch.undo()
    assert info.value.saved == 40
    assert info.value.finish_command == f"python -m torchparam.run resume={tmp_path} steps=40"
    stopped = json.loads((tmp_path / "summary.json").read_text())
    assert stopped["status"] == "interrupted" and "final_greedy_return" not in stopped
    reward = np.load(tmp_path / "metrics.npz")["reward"]
    finish = [f"resume={tmp_path}", "steps=40"]
    summary = run_experiment(compose_config(*finish), tmp_path, overrides=finish)
    assert summary["status"] == "ok" and summary["env_steps"] == 40 and summary["steps_done"] == 40
    assert len(summary["final_greedy_return_per_run"]) == 2
    np.testing.assert_array_equal(np.load(tmp_path / "metrics.npz")["reward"], reward)  # no step was added
    with pytest.raises(ConfigError, match="resume: the run already finished at step 40; steps must exceed it"):
        run_experiment(compose_config(*finish), tmp_path, overrides=finish)
    with pytest.raises(ConfigError, match=r"resume: steps must be at least the 40 steps already done \(steps=40 "
                                          r"finishes an interrupted run.*got steps=39"):
        run_experiment(compose_config(f"resume={tmp_path}", "steps=39"), tmp_path,
                       overrides=[f"resume={tmp_path}", "steps=39"])


def test_a_second_signal_stops_mid_step_and_keeps_the_last_periodic_checkpoint(tmp_path, monkeypatch):
    """For a step that hangs: the second signal raises at once, the checkpoint of step 40 stays, and its resume
    command names step 40, from which the run continues bit for bit."""
    args = ["runs=2", "steps=120", "env.switch_period=50", "checkpoint_every=40"]
    sigterm_at_step(monkeypatch, EngagementTask, 70, times=2)  # the second raises KeyboardInterrupt inside the step
    with pytest.raises(Interrupted) as info:
        try:
            run_experiment(compose_config(*args), tmp_path / "a")
        except KeyboardInterrupt:  # not caught by the run: fail this test, not the session
            pytest.fail("the second signal escaped run_experiment")
    monkeypatch.undo()
    assert info.value.step == 69 and info.value.saved == 40  # step 70 never completed
    assert info.value.resume_command == f"python -m torchparam.run resume={tmp_path / 'a'} steps=120"
    assert info.value.finish_command == f"python -m torchparam.run resume={tmp_path / 'a'} steps=40"
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["status"] == "interrupted"
    resume = [f"resume={tmp_path / 'a'}", "steps=120"]
    run_experiment(compose_config(*args, *resume), tmp_path / "a", overrides=resume)
    run_experiment(compose_config(*args), tmp_path / "b")
    a, b = np.load(tmp_path / "a" / "metrics.npz"), np.load(tmp_path / "b" / "metrics.npz")
    for name in b:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_without_a_checkpoint_an_interrupted_run_offers_no_resume(tmp_path, monkeypatch):
    sigterm_at_step(monkeypatch, EngagementTask, 10)
    with pytest.raises(Interrupted) as info:
        run_experiment(compose_config("checkpoint=false"), tmp_path)
    assert info.value.step == 10 and info.value.saved is None and info.value.finish_command is None
    assert not (tmp_path / "checkpoint.pt").exists()


def test_ended_as_reads_the_status_only_of_the_summary_of_that_step(tmp_path):
    from torchparam.app import ended_as

    assert ended_as(tmp_path, 100) is None  # no summary (a process killed with SIGKILL)
    (tmp_path / "summary.json").write_text(json.dumps({"status": "ok", "steps_done": 100}))
    assert ended_as(tmp_path, 100) == "ok"
    assert ended_as(tmp_path, 150) is None  # a later resume was killed after its checkpoint at 150
    (tmp_path / "summary.json").write_text("{not json")
    assert ended_as(tmp_path, 100) is None


def _small_files():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG instead of killing
    resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))


def test_a_full_disk_stops_with_one_line_and_keeps_the_small_artifacts(tmp_path):
    res = cli("runs=10", "steps=2000", f"hydra.run.dir={tmp_path}", preexec_fn=_small_files)
    assert res.returncode == 4, res.stderr
    assert res.stderr.count("\n") == 1 and "could not write" in res.stderr and "Traceback" not in res.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())  # TensorBoard failed first, at flush_every
    assert summary["status"] == "failed" and summary["steps_done"] == 1000 and summary["mean_engagement"] >= 0
    assert (tmp_path / "error.txt").read_text().startswith("OutputError: ")
    assert not list(tmp_path.glob("*.tmp*")), "no partial file is left behind"
    assert not (tmp_path / "checkpoint.pt").exists(), "no checkpoint without the metrics.npz it needs"
