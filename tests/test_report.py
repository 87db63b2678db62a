"""``python -m torchparam.report``: grouping jobs into models, pooled statistics, failed jobs, errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from torchparam import report

T = 40
SCHEDULE_ACTION = np.array([1] * 20 + [5] * 20)  # a2 for 20 steps, then a6
SCHEDULE_PARAM = np.array([-50.0] * 20 + [50.0] * 20)
TARGETS = {"fixed": "torchparam.explore.fixed.FixedExplorer", "meta": "torchparam.explore.meta.MetaExplorer",
           "kalman": "torchparam.explore.kalman.KalmanExplorer"}


def make_job(path: Path, seed=0, runs=2, explorer="fixed", sigma=20.0, overrides=(), steps=T, level=0.0,
             status="ok", error=None, metrics=True, grid=None):
    """A job folder as ``python -m torchparam.run`` writes it; engagement = level + seed + run index + step/T."""
    path.mkdir(parents=True)
    config = {"env": {"_target_": "torchparam.envs.engagement.EngagementTask", "switch_period": 20},
              "agent": {"_target_": "torchparam.agent.ParamActorCritic", "gamma": 0.9},
              "explorer": {"_target_": TARGETS[explorer], "sigma": sigma},
              "seed": seed, "runs": runs, "steps": steps, "progress": False}
    (path / ".hydra").mkdir()
    (path / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    (path / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(list(overrides)))
    (path / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump(
        {"hydra": {"runtime": {"choices": {"explorer": explorer, "env": "engagement", "hydra/launcher": "basic"}}}}))
    engagement = level + seed + np.arange(runs)[:, None] + np.arange(steps)[None, :] / steps
    if metrics:
        np.savez(path / "metrics.npz", engagement=engagement.astype(np.float32),
                 optimal_action=SCHEDULE_ACTION[:steps], optimal_param=SCHEDULE_PARAM[:steps],
                 **{f"sweep_{k}": np.asarray(v, dtype=np.float32) for k, v in (grid or {}).items()})
    (path / "summary.json").write_text(json.dumps({"status": status, "runs": runs, "steps_done": steps,
                                                   "mean_engagement": float(engagement.mean())}))
    if error:
        (path / "error.txt").write_text(error)
    return engagement


def read_json(out: Path) -> dict:
    return json.loads((out / "report.json").read_text())


def test_jobs_differing_only_in_seed_and_runs_are_one_population_of_all_their_runs(tmp_path):
    curves = [make_job(tmp_path / "sweep" / str(i), seed=i, runs=3 if i < 3 else 1, overrides=[f"seed={i}", "runs=3"])
              for i in range(4)]
    assert report.main([str(tmp_path / "sweep")]) == 0
    result = read_json(tmp_path / "sweep" / "report")
    (model,) = result["models"]
    pooled = np.concatenate(curves)
    assert model["runs"] == 10 and model["jobs"] == ["0", "1", "2", "3"] and model["seeds"] == [0, 1, 2, 3]
    assert model["label"] == "fixed"
    assert model["mean"] == pytest.approx(pooled.mean(), rel=1e-6)
    assert model["sd_over_runs"] == pytest.approx(pooled.mean(1).std(), rel=1e-6)
    first, second = model["phases"]
    assert (first["start"], first["stop"], first["action"], first["param"]) == (0, 20, "a2", -50.0)
    assert (second["start"], second["stop"], second["action"]) == (20, 40, "a6")
    assert second["mean"] == pytest.approx(pooled[:, 20:].mean(), rel=1e-6)
    assert second["sd_over_runs"] == pytest.approx(pooled[:, 20:].mean(1).std(), rel=1e-6)


def test_explorer_sweep_gives_one_line_per_explorer_pooling_its_seeds(tmp_path):
    for i, (explorer, seed) in enumerate((e, s) for e in ("fixed", "meta", "kalman") for s in (0, 1)):
        make_job(tmp_path / str(i), seed=seed, explorer=explorer, overrides=[f"explorer={explorer}", f"seed={seed}"],
                 level=10.0 * (i // 2))
    assert report.main([str(tmp_path)]) == 0
    models = read_json(tmp_path / "report")["models"]
    assert [m["label"] for m in models] == ["fixed", "meta", "kalman"]
    assert [m["jobs"] for m in models] == [["0", "1"], ["2", "3"], ["4", "5"]]
    assert [m["runs"] for m in models] == [4, 4, 4]
    assert models[1]["mean"] == pytest.approx(10 + np.mean([0, 1, 1, 2]) + (T - 1) / (2 * T), rel=1e-6)


def test_overrides_that_differ_name_the_models_and_shared_ones_do_not(tmp_path):
    for i, sigma in enumerate((10.0, 19.0, 10.0)):
        make_job(tmp_path / str(i), seed=i, sigma=sigma, level=1.0 if sigma == 19.0 else 0.0,
                 overrides=[f"explorer.sigma={sigma:g}", "steps=40", f"seed={i}"])
    assert report.main([str(tmp_path), "--sort", "mean"]) == 0
    models = read_json(tmp_path / "report")["models"]
    assert sorted(m["label"] for m in models) == ["fixed explorer.sigma=10", "fixed explorer.sigma=19"]
    by_label = {m["label"]: m for m in models}
    assert by_label["fixed explorer.sigma=10"]["jobs"] == ["0", "2"]
    assert [m["mean"] for m in models] == sorted((m["mean"] for m in models), reverse=True)
    # sigma 19's one job (seed 1, level 1) averages 2.5 + (T - 1) / 2T, sigma 10's two (seeds 0, 2) 1.5 + ...
    assert [m["label"] for m in models] == ["fixed explorer.sigma=19", "fixed explorer.sigma=10"]


def test_label_option_groups_jobs_by_the_chosen_config_keys(tmp_path):
    for i in range(4):
        make_job(tmp_path / str(i), seed=i, explorer=("fixed", "meta")[i % 2], sigma=10.0 * (i % 2))
    assert report.main([str(tmp_path), "--label", "seed"]) == 0
    assert [m["label"] for m in read_json(tmp_path / "report")["models"]] == ["seed=0", "seed=1", "seed=2", "seed=3"]
    out = tmp_path / "by_explorer"
    assert report.main([str(tmp_path), "--label", "explorer,explorer.sigma", "--out", str(out)]) == 0
    models = read_json(out)["models"]
    assert [(m["label"], m["runs"]) for m in models] == [("explorer=fixed explorer.sigma=0", 4),
                                                          ("explorer=meta explorer.sigma=10", 4)]


def test_failed_jobs_are_named_with_their_reason_and_never_stop_the_report(tmp_path, capsys):
    make_job(tmp_path / "0", seed=0)
    make_job(tmp_path / "1", seed=1, status="failed",
             error="RuntimeError: non-finite theta at step 12\n\nTraceback ...")
    make_job(tmp_path / "2", seed=2, metrics=False)
    make_job(tmp_path / "3", seed=3, status="interrupted")
    (tmp_path / "4" / ".hydra").mkdir(parents=True)  # a job that never got past Hydra's own files
    (tmp_path / "4" / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"seed": 4}))
    assert report.main([str(tmp_path)]) == 0
    result = read_json(tmp_path / "report")
    assert result["models"][0]["jobs"] == ["0"]
    assert {f["job"]: f["reason"] for f in result["failed"]} == {
        "1": "RuntimeError: non-finite theta at step 12",
        "2": "no metrics.npz",
        "3": 'summary.json has "status": "interrupted" at step 40',
        "4": "no metrics.npz",
    }
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## Failed jobs (4)" in md and "- `1`: RuntimeError: non-finite theta at step 12" in md
    assert "RuntimeError: non-finite theta" in capsys.readouterr().out


def test_report_writes_png_markdown_table_and_json_with_the_same_numbers(tmp_path):
    make_job(tmp_path / "0", seed=0, explorer="fixed", overrides=["explorer=fixed"])
    make_job(tmp_path / "1", seed=0, explorer="meta", overrides=["explorer=meta"], level=5.0)
    assert report.main([str(tmp_path)]) == 0
    out = tmp_path / "report"
    assert (out / "report.png").stat().st_size > 10_000
    models = read_json(out)["models"]
    lines = (out / "report.md").read_text().splitlines()
    header = next(line for line in lines if line.startswith("| model"))
    assert header == "| model | runs | jobs | mean engagement | a2 -50 [0, 20) | a6 50 [20, 40) |"
    meta_row = next(line for line in lines if line.startswith("| meta"))
    m = models[1]
    expected = [f"{m['mean']:.3f} ± {m['sd_over_runs']:.3f}"] + [f"{p['mean']:.3f} ± {p['sd_over_runs']:.3f}"
                                                                  for p in m["phases"]]
    assert meta_row == "| meta | 2 | 1 | " + " | ".join(expected) + " |"


def test_a_second_report_does_not_read_the_first_reports_outputs(tmp_path):
    make_job(tmp_path / "0")
    assert report.main([str(tmp_path)]) == 0
    make_job(tmp_path / "report" / "decoy", seed=5)  # anything under the output folder, a job's files included
    assert report.main([str(tmp_path)]) == 0
    r = read_json(tmp_path / "report")
    assert [m["jobs"] for m in r["models"]] == [["0"]] and r["failed"] == []


def test_a_single_run_directory_is_a_job_named_after_it(tmp_path):
    make_job(tmp_path / "run1", seed=3)
    assert report.main([str(tmp_path / "run1"), "--out", str(tmp_path / "out")]) == 0
    assert read_json(tmp_path / "out")["models"][0]["jobs"] == ["run1"]


def test_several_directories_pool_into_one_report_with_jobs_named_by_directory(tmp_path):
    make_job(tmp_path / "a" / "0", seed=0)
    make_job(tmp_path / "b" / "0", seed=1)
    assert report.main([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "out")]) == 0
    (model,) = read_json(tmp_path / "out")["models"]
    assert model["jobs"] == ["a/0", "b/0"] and model["runs"] == 4


def test_same_seed_in_one_model_is_noted_as_copies(tmp_path):
    make_job(tmp_path / "0", seed=7, overrides=["figure=true"])
    make_job(tmp_path / "1", seed=7, overrides=["figure=false"])
    assert report.main([str(tmp_path)]) == 0
    (note,) = read_json(tmp_path / "report")["notes"]
    assert "jobs 0 and 1 have the same seed 7" in note


def test_jobs_of_a_model_with_a_different_number_of_steps_are_left_out_with_the_reason(tmp_path):
    make_job(tmp_path / "0", seed=0, steps=40)
    make_job(tmp_path / "1", seed=1, steps=30)
    assert report.main([str(tmp_path), "--label", "explorer"]) == 0
    result = read_json(tmp_path / "report")
    assert result["models"][0]["jobs"] == ["0"]
    assert result["failed"] == [{"job": "1", "path": str(tmp_path / "1"),
                                 "reason": "T=30 steps, but the model 'explorer=fixed' has T=40 (job 0)"}]


def test_optuna_results_are_carried_into_the_report(tmp_path):
    make_job(tmp_path / "0", sigma=19.0, overrides=["explorer.sigma=19.0"])
    (tmp_path / "optimization_results.yaml").write_text(yaml.safe_dump(
        {"name": "optuna", "best_params": {"explorer.sigma": 19.0}, "best_value": 6.0}))
    assert report.main([str(tmp_path)]) == 0
    (study,) = read_json(tmp_path / "report")["optuna"]
    assert study["best_value"] == 6.0 and study["best_params"] == {"explorer.sigma": 19.0}
    assert "best value 6.0" in (tmp_path / "report" / "report.md").read_text()


def test_a_directory_without_jobs_is_an_error_naming_it(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert report.main([str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert f"no job directories under {tmp_path / 'empty'}" in err and ".hydra/config.yaml" in err
    assert report.main([str(tmp_path / "missing")]) == 2
    assert f"{tmp_path / 'missing'} is not a directory" in capsys.readouterr().err


def test_only_failed_jobs_exit_1_naming_the_directory_and_still_list_them(tmp_path, capsys):
    make_job(tmp_path / "0", status="failed", error="ValueError: boom")
    assert report.main([str(tmp_path)]) == 1
    assert f"no job under {tmp_path} could be read (1 failed)" in capsys.readouterr().err
    assert read_json(tmp_path / "report")["failed"][0]["reason"] == "ValueError: boom"


def test_an_unknown_label_key_is_an_error_naming_the_key(tmp_path, capsys):
    make_job(tmp_path / "0")
    assert report.main([str(tmp_path), "--label", "explorer.sgima"]) == 2
    assert "--label explorer.sgima: no job's config has this key" in capsys.readouterr().err


def test_a_grid_on_the_run_axis_splits_into_one_model_per_grid_point_pooled_across_jobs(tmp_path):
    grid = {"explorer.sigma": [5.0, 5.0, 19.0, 19.0]}  # 2 runs per value, as +sweep.explorer.sigma=[5,19] runs=2 writes
    curves = [make_job(tmp_path / str(i), seed=i, runs=4, grid=grid, overrides=[f"seed={i}"]) for i in range(2)]
    assert report.main([str(tmp_path)]) == 0
    result = read_json(tmp_path / "report")
    assert [(m["label"], m["runs"]) for m in result["models"]] == [("fixed explorer.sigma=5", 4),
                                                                    ("fixed explorer.sigma=19", 4)]
    assert result["models"][1]["jobs"] == ["0[explorer.sigma=19]", "1[explorer.sigma=19]"]
    pooled = np.concatenate([c[2:] for c in curves])
    assert result["models"][1]["mean"] == pytest.approx(pooled.mean(), rel=1e-6)
    assert result["notes"] == []


# ---------------------------------------------------------------- real jobs written by the CLI

ROOT = Path(__file__).resolve().parents[1]
QUIET = ("figure=false", "checkpoint=false", "progress=false")


def cli_job(path: Path, *overrides: str) -> dict:
    """Run ``python -m torchparam.run`` into ``path``; return its metrics.npz arrays."""
    cmd = [sys.executable, "-m", "torchparam.run", *overrides, *QUIET, f"hydra.run.dir={path}"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    with np.load(path / "metrics.npz") as data:
        return dict(data)


def segment_means(arrays: dict, key: str = "engagement") -> np.ndarray:
    """Each run's mean, by hand, from the per-run segment sums that metrics.keep=mean writes."""
    segments = len(arrays["segment_start"])
    sums = arrays[f"{key}_segment_sum"].reshape(segments, -1).sum(0)
    return sums / arrays[f"{key}_segment_count"].reshape(segments, -1).sum(0)


@pytest.fixture(scope="module")
def cli_jobs(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    return root, {
        "mean": cli_job(root / "pool" / "mean", "runs=3", "steps=60", "seed=0", "metrics.keep=mean"),
        "full": cli_job(root / "pool" / "full", "runs=4", "steps=60", "seed=1"),
        "grid": cli_job(root / "grid" / "0", "runs=2", "steps=60", "metrics.keep=mean", "+sweep.explorer.sigma=[5,19]"),
    }


def test_a_keep_mean_job_counts_and_spreads_its_runs_from_the_segment_sums(cli_jobs, tmp_path):
    root, arrays = cli_jobs
    assert report.main([str(root / "pool" / "mean"), "--out", str(tmp_path)]) == 0
    (model,) = read_json(tmp_path)["models"]
    per_run = segment_means(arrays["mean"])
    assert arrays["mean"]["engagement"].shape == (1, 60) and len(per_run) == 3
    assert model["runs"] == 3  # the report read the [1, T] mean as one run with sd 0
    assert model["mean"] == pytest.approx(per_run.mean(), rel=1e-9)
    assert model["sd_over_runs"] == pytest.approx(per_run.std(), rel=1e-9) and model["sd_over_runs"] > 0
    written = json.loads((root / "pool" / "mean" / "summary.json").read_text())
    assert (model["mean"], model["sd_over_runs"]) == pytest.approx(
        (written["mean_engagement"], written["sd_engagement_over_runs"]), rel=1e-12)
    assert "metrics.keep=mean" in read_json(tmp_path)["notes"][0]


def test_a_keep_mean_job_pooled_with_a_full_job_adds_its_true_number_of_runs(cli_jobs, tmp_path):
    root, arrays = cli_jobs
    assert report.main([str(root / "pool"), "--out", str(tmp_path)]) == 0
    (model,) = read_json(tmp_path)["models"]
    per_run = np.concatenate([arrays["full"]["engagement"].astype(np.float64).mean(1), segment_means(arrays["mean"])])
    assert model["runs"] == 4 + 3 and model["jobs"] == ["full", "mean"]
    assert model["mean"] == pytest.approx(per_run.mean(), rel=1e-6)
    assert model["sd_over_runs"] == pytest.approx(per_run.std(), abs=1e-6)  # float32 per-run means of the full job
    assert (tmp_path / "report.png").is_file()


def test_a_keep_mean_run_axis_sweep_keeps_its_grid_points_apart(cli_jobs, tmp_path):
    root, arrays = cli_jobs
    assert report.main([str(root / "grid"), "--out", str(tmp_path)]) == 0
    result = read_json(tmp_path)
    sigma, per_run = arrays["grid"]["sweep_explorer.sigma"], segment_means(arrays["grid"])
    assert sigma.tolist() == [5.0, 5.0, 19.0, 19.0]
    assert [(m["label"], m["runs"]) for m in result["models"]] == [("fixed explorer.sigma=5", 2),
                                                                    ("fixed explorer.sigma=19", 2)]
    for model, value in zip(result["models"], (5.0, 19.0)):
        assert model["mean"] == pytest.approx(per_run[sigma == value].mean(), rel=1e-9)
        assert model["sd_over_runs"] == pytest.approx(per_run[sigma == value].std(), rel=1e-9)
    assert all("report.png does not draw it" in note for note in result["notes"]) and len(result["notes"]) == 2
    assert result["figures"] == {}


def test_a_keep_mean_job_without_segment_sums_is_refused_naming_what_is_missing(tmp_path):
    make_job(tmp_path / "0", runs=1)
    config = yaml.safe_load((tmp_path / "0" / ".hydra" / "config.yaml").read_text())
    (tmp_path / "0" / ".hydra" / "config.yaml").write_text(yaml.safe_dump({**config, "metrics": {"keep": "mean"}}))
    make_job(tmp_path / "1", seed=1)
    assert report.main([str(tmp_path)]) == 0
    result = read_json(tmp_path / "report")
    assert [m["jobs"] for m in result["models"]] == [["1"]]
    (failed,) = result["failed"]
    assert failed["job"] == "0" and "metrics.keep=mean, but metrics.npz has no 'engagement_segment_sum'" in \
        failed["reason"]


def test_episodic_jobs_rank_by_episode_return_and_mixed_tasks_get_a_table_each(cli_jobs, tmp_path):
    root, _ = cli_jobs
    platform = cli_job(tmp_path / "jobs" / "platform", "experiment=platform_meta", "runs=2", "steps=200")
    cli_job(tmp_path / "jobs" / "engagement", "runs=2", "steps=60")
    assert report.main([str(tmp_path / "jobs"), "--out", str(tmp_path / "out")]) == 0
    result = read_json(tmp_path / "out")
    engagement, episodic = result["models"]
    per_run = np.nanmean(platform["episode_return"].astype(np.float64), axis=1)
    assert (episodic["metric"], episodic["runs"]) == ("episode_return", 2)  # it was the per-step reward
    assert episodic["mean"] == pytest.approx(per_run.mean(), rel=1e-6)  # summary.json's float32 per-run means
    assert episodic["sd_over_runs"] == pytest.approx(per_run.std(), abs=1e-6)
    written = json.loads((tmp_path / "jobs" / "platform" / "summary.json").read_text())
    assert episodic["mean"] == pytest.approx(written["mean_episode_return"], rel=1e-12)
    assert engagement["metric"] == "engagement"
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| model | runs | jobs | mean engagement |" in md and "| model | runs | jobs | mean episode_return |" in md
    assert result["figures"] == {"engagement": "report.png", "episode_return": "report_episode_return.png"}
    assert (tmp_path / "out" / "report_episode_return.png").stat().st_size > 10_000


def test_run_axis_sweep_arrays_that_are_not_one_per_run_are_refused_not_merged(tmp_path):
    make_job(tmp_path / "0", runs=4, grid={"explorer.sigma": [5.0, 19.0]})
    make_job(tmp_path / "1", seed=1)
    assert report.main([str(tmp_path)]) == 0
    result = read_json(tmp_path / "report")
    assert [m["jobs"] for m in result["models"]] == [["1"]]
    assert result["failed"][0]["reason"] == ("run-axis sweep arrays 'sweep_explorer.sigma' [2] are not one value per "
                                             "run [4]: its grid points cannot be told apart")


def test_deep_jobs_show_and_rank_by_their_final_greedy_scores(tmp_path):
    """The training return mixes in the exploration; the greedy evaluation at the end is the benchmark's score."""
    for name, level, greedy in (("a", 5.0, [0.2, 0.4]), ("b", 0.0, [0.9, 1.0])):
        path = tmp_path / "jobs" / name
        make_job(path, sigma=float(len(name) + level), overrides=[f"explorer.sigma={level}"], level=level)
        summary = json.loads((path / "summary.json").read_text())
        summary.update(final_greedy_return_per_run=greedy, final_greedy_success_per_run=[0.0, 0.5])
        (path / "summary.json").write_text(json.dumps(summary))
    result = report.report([tmp_path / "jobs"], tmp_path / "out", sort="mean")
    first, second = result["models"]
    # b: a worse training return, a better greedy one
    assert first["label"] == "fixed explorer.sigma=0" and first["mean"] < second["mean"]
    assert first["final_greedy_return"] == pytest.approx(0.95) and first["final_greedy_return_sd_over_runs"] == \
        pytest.approx(0.05)
    assert second["final_greedy_success"] == pytest.approx(0.25)
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| final greedy return | final greedy success |" in md and "| 0.950 ± 0.050 | 0.250 ± 0.250 |" in md


def test_kept_best_policies_get_their_own_columns(tmp_path):
    for name, best in (("a", [0.5, 0.7]), ("b", None)):
        path = tmp_path / "jobs" / name
        make_job(path, seed=1 if name == "a" else 7)
        summary = json.loads((path / "summary.json").read_text())
        summary.update(final_greedy_return_per_run=[0.2, 0.4])
        if best is not None:
            summary.update(best_greedy_return_per_run=best)
        (path / "summary.json").write_text(json.dumps(summary))
    (model,) = report.report([tmp_path / "jobs"], tmp_path / "out")["models"]  # two seeds: one population
    assert "best_greedy_return" not in model  # one job without it: not pooled over part of the runs
    summary = json.loads((tmp_path / "jobs" / "b" / "summary.json").read_text())
    summary.update(best_greedy_return_per_run=[0.9, 0.9])
    (tmp_path / "jobs" / "b" / "summary.json").write_text(json.dumps(summary))
    (model,) = report.report([tmp_path / "jobs"], tmp_path / "out")["models"]
    assert model["best_greedy_return"] == pytest.approx(0.75) and model["final_greedy_return"] == pytest.approx(0.3)
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| final greedy return | best greedy return |" in md and "Best greedy: the same episodes" in md
