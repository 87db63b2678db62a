"""Sweeps past one process: Hydra launchers, the Optuna search, failing jobs, and TensorBoard HParams."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from torchparam import report

ROOT = Path(__file__).resolve().parents[1]
TINY = ("runs=2", "steps=100", "figure=false", "checkpoint=false")


def multirun(sweep_dir: Path, *overrides: str, timeout: int = 240) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "torchparam.run", "-m", *overrides, f"hydra.sweep.dir={sweep_dir}"]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def job_overrides(job_dir: Path) -> dict[str, str]:
    return dict(o.split("=", 1) for o in yaml.safe_load((job_dir / ".hydra" / "overrides.yaml").read_text()))


def summaries(sweep_dir: Path, jobs: int) -> list[dict]:
    found = sorted(p.name for p in sweep_dir.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert found == [str(i) for i in range(jobs)], f"expected job dirs 0..{jobs - 1} in {sweep_dir}, got {found}"
    for i in range(jobs):
        assert (sweep_dir / str(i) / "metrics.npz").is_file(), f"job {i}: no metrics.npz"
    return [json.loads((sweep_dir / str(i) / "summary.json").read_text()) for i in range(jobs)]


def assert_two_seeds_pool_into_one_model(sweep_dir: Path) -> None:
    first, second = summaries(sweep_dir, 2)
    assert (first["config"]["seed"], second["config"]["seed"]) == (0, 1)
    a, b = (np.load(sweep_dir / str(i) / "metrics.npz") for i in range(2))
    assert a["engagement"].shape == b["engagement"].shape == (2, 100)
    assert not np.array_equal(a["param"], b["param"]), "seeds 0 and 1 gave identical runs"
    assert report.main([str(sweep_dir)]) == 0
    (model,) = json.loads((sweep_dir / "report" / "report.json").read_text())["models"]
    assert model["runs"] == 4 and model["jobs"] == ["0", "1"]
    pooled = np.concatenate([a["engagement"], b["engagement"]]).astype(np.float64)
    assert model["mean"] == pytest.approx(pooled.mean(), rel=1e-5)
    assert model["mean"] == pytest.approx((first["mean_engagement"] + second["mean_engagement"]) / 2, rel=1e-5)


@pytest.fixture(scope="module")
def joblib_sweep(tmp_path_factory):
    sweep_dir = tmp_path_factory.mktemp("joblib")
    res = multirun(sweep_dir, "hydra/launcher=joblib", "seed=0,1", *TINY)
    assert res.returncode == 0, res.stderr
    return sweep_dir


def test_joblib_sweep_writes_a_run_dir_per_job_that_the_report_pools(joblib_sweep):
    assert_two_seeds_pool_into_one_model(joblib_sweep)


def test_submitit_local_sweep_writes_a_run_dir_per_job_that_the_report_pools(tmp_path):
    res = multirun(tmp_path, "hydra/launcher=submitit_local", "seed=0,1", *TINY)
    assert res.returncode == 0, res.stderr
    assert (tmp_path / ".submitit").is_dir(), "submitit_local kept no .submitit/ job folder"
    assert_two_seeds_pool_into_one_model(tmp_path)


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_ray_launcher") is None,
                    reason="hydra-ray-launcher is not installed: it pins cloudpickle<3, which the joblib launcher's "
                           "joblib>=1.5 refuses, so it is the separate `ray` extra (docs/SWEEPS.md)")
def test_ray_sweep_on_a_local_ray_writes_a_run_dir_per_job_that_the_report_pools(tmp_path):
    res = multirun(tmp_path, "hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2",
                   "+hydra.launcher.ray.init.include_dashboard=false", "seed=0,1", *TINY)
    assert res.returncode == 0, res.stderr
    assert_two_seeds_pool_into_one_model(tmp_path)


def test_submitit_slurm_example_composes_into_the_slurm_launcher_with_its_values():
    cmd = [sys.executable, "-m", "torchparam.run", "hydra/launcher=submitit_slurm_example",
           "hydra.launcher.partition=cpu", "--cfg", "hydra", "-p", "hydra.launcher"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    launcher = yaml.safe_load(res.stdout)
    assert launcher["_target_"] == "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
    assert (launcher["partition"], launcher["timeout_min"], launcher["array_parallelism"]) == ("cpu", 120, 64)


def test_optuna_search_runs_4_trials_and_records_the_best_sigma_and_beta(tmp_path):
    res = multirun(tmp_path, "experiment=tune_fixed_sigma", "hydra.sweeper.n_trials=4", "runs=2", "steps=100",
                   "checkpoint=false")
    assert res.returncode == 0, res.stderr
    jobs = summaries(tmp_path, 4)
    trials = []
    for i, summary in enumerate(jobs):
        overrides = job_overrides(tmp_path / str(i))
        sigma, beta = float(overrides["explorer.sigma"]), float(overrides["explorer.beta"])
        assert 1.0 <= sigma <= 40.0 and 0.5 <= beta <= 50.0, (sigma, beta)
        assert summary["config"]["explorer"]["sigma"] == pytest.approx(sigma)
        assert summary["config"]["explorer"]["beta"] == pytest.approx(beta)
        assert summary["config"]["env"]["switch_period"] == 1000 and summary["steps_done"] == 100
        trials.append((summary["mean_engagement"], sigma, beta))
    assert len({t[1] for t in trials}) == 4, "the sampler proposed the same sigma twice"
    best = yaml.safe_load((tmp_path / "optimization_results.yaml").read_text())
    assert best["best_value"] == pytest.approx(max(t[0] for t in trials), rel=1e-6)
    assert (best["best_value"], best["best_params"]["explorer.sigma"], best["best_params"]["explorer.beta"]) in [
        pytest.approx(t, rel=1e-6) for t in trials]
    assert report.main([str(tmp_path), "--sort", "mean"]) == 0
    result = json.loads((tmp_path / "report" / "report.json").read_text())
    assert len(result["models"]) == 4 and result["models"][0]["mean"] == pytest.approx(best["best_value"], rel=1e-5)
    assert result["optuna"][0]["best_value"] == best["best_value"]


def test_a_failing_job_never_stops_the_other_jobs_and_the_report_names_it(tmp_path):
    # job 0 fails while building (a ConfigError), job 1 is fine; the report pools what ran and names the failure.
    # The basic launcher runs jobs in this one process, so it is the one a job's sys.exit or raise would stop.
    multirun(tmp_path, "env.switch_period=0,50", "runs=2", "steps=60", "figure=false", "checkpoint=false")
    assert (tmp_path / "1" / "metrics.npz").is_file(), "job 1 did not run after job 0 failed"
    assert (tmp_path / "0" / "error.txt").read_text().startswith("ConfigError: env.switch_period must be a positive")
    assert report.main([str(tmp_path)]) == 0
    result = json.loads((tmp_path / "report" / "report.json").read_text())
    assert [m["jobs"] for m in result["models"]] == [["1"]]
    assert [(f["job"], f["reason"]) for f in result["failed"]] == [
        ("0", "ConfigError: env.switch_period must be a positive integer, got 0")]


def test_a_failing_trial_never_stops_the_optuna_study(tmp_path):
    # sigma <= 0 is refused by the explorer: those trials fail, the study goes on and keeps the best of the others
    multirun(tmp_path, "experiment=tune_fixed_sigma", "hydra.sweeper.n_trials=4", "explorer.sigma=interval(-40,40)",
             "runs=2", "steps=30", "checkpoint=false")
    sigmas = [float(job_overrides(tmp_path / str(i))["explorer.sigma"]) for i in range(4)]
    refused = [str(i) for i, s in enumerate(sigmas) if s <= 0]
    assert refused, f"the seeded sampler drew no sigma <= 0 ({sigmas}): the test needs another seed"
    assert all((tmp_path / str(i) / ("error.txt" if s <= 0 else "metrics.npz")).is_file() for i, s in enumerate(sigmas))
    best = yaml.safe_load((tmp_path / "optimization_results.yaml").read_text())
    assert best["best_params"]["explorer.sigma"] > 0
    assert report.main([str(tmp_path)]) == 0
    failed = json.loads((tmp_path / "report" / "report.json").read_text())["failed"]
    assert [f["job"] for f in failed] == refused
    assert all(f["reason"].startswith("ConfigError: explorer.sigma must be a finite number > 0") for f in failed)


# ------------------------------------------------------------------ HParams

def hparams_sessions(log_dir: Path) -> dict:
    """{run: (hparams, metric tags)} as TensorBoard's HParams plugin reads them."""
    from tensorboard.backend.event_processing.event_multiplexer import EventMultiplexer
    from tensorboard.plugins.hparams import metadata, plugin_data_pb2

    mux = EventMultiplexer()
    mux.AddRunsFromDirectory(str(log_dir))
    mux.Reload()
    sessions = {}
    for run, tags in mux.PluginRunToTagToContent(metadata.PLUGIN_NAME).items():
        data = {tag: plugin_data_pb2.HParamsPluginData.FromString(content) for tag, content in tags.items()}
        start = data[metadata.SESSION_START_INFO_TAG].session_start_info
        values = {k: (v.number_value if v.HasField("number_value") else v.string_value if v.HasField("string_value")
                      else v.bool_value) for k, v in start.hparams.items()}
        experiment = data[metadata.EXPERIMENT_TAG].experiment
        sessions[run] = (values, [m.name.tag for m in experiment.metric_infos], mux.Scalars)
    return sessions


def test_dashboard_hparams_go_into_the_runs_own_tb_folder_with_lists_as_text(tmp_path):
    from torchparam.dashboard import Dashboard
    from torchparam.hparams import run_hparams

    config = {"env": {"switch_period": 1000, "alternate": [{"action": "a2", "param": -50.0}], "schedule": None},
              "agent": {"hidden": [], "gamma": 0.9}, "explorer": {"sigma": 19.0, "beta": 4.0},
              "seed": 3, "runs": 10, "steps": 4000, "progress": False}
    dashboard = Dashboard(tmp_path / "tb", 6)
    dashboard.add_hparams(run_hparams(config), {"summary/mean_engagement": 6.25})
    dashboard.close()
    assert [p.name for p in (tmp_path / "tb").iterdir() if p.is_dir()] == [], "add_hparams made a sub-folder"
    ((run, (values, metric_tags, scalars)),) = hparams_sessions(tmp_path).items()
    assert run == "tb"
    assert values["explorer.sigma"] == 19.0 and values["seed"] == 3.0 and values["steps"] == 4000.0
    assert values["env.alternate"] == '[{"action":"a2","param":-50.0}]' and values["env.schedule"] == "null"
    assert values["agent.hidden"] == "[]" and "progress" not in values
    assert metric_tags == ["summary/mean_engagement"]
    assert [e.value for e in scalars(run, "summary/mean_engagement")] == [6.25]


def test_every_sweep_job_logs_its_hparams_and_mean_engagement_for_one_dashboard(joblib_sweep):
    sessions = hparams_sessions(joblib_sweep)
    assert sorted(sessions) == ["0/tb", "1/tb"], f"HParams sessions found: {sorted(sessions)}"
    for i in range(2):
        values, metric_tags, scalars = sessions[f"{i}/tb"]
        summary = json.loads((joblib_sweep / str(i) / "summary.json").read_text())
        assert values["seed"] == i and values["runs"] == 2 and values["explorer.sigma"] == 19.0  # the default
        assert "summary/mean_engagement" in metric_tags
        (event,) = scalars(f"{i}/tb", "summary/mean_engagement")
        assert event.value == pytest.approx(summary["mean_engagement"], rel=1e-6)
