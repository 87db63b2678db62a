"""summary.py: per-phase and overall statistics and the headline metric, checked against hand-computed numbers."""

import ast
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from torchparam import summary
from torchparam.summary import headline, headline_metric, per_run_means, pool, run_count, summarize

ROOT = Path(__file__).resolve().parents[1]
# 3 runs, 6 steps, a schedule a1 mu=-50 for steps 0..2, then a3 mu=50
ENGAGEMENT = np.array([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                       [2.0, 2.0, 2.0, 8.0, 8.0, 8.0],
                       [0.0, 0.0, 3.0, 3.0, 3.0, 3.0]])
ACTION = np.array([0, 0, 0, 2, 2, 2])
PARAM = np.array([-50.0, -50.0, -50.0, 50.0, 50.0, 50.0])


def full_arrays(**extra):
    return {"engagement": ENGAGEMENT, "reward": ENGAGEMENT / 10, "optimal_action": ACTION, "optimal_param": PARAM,
            **extra}


def mean_arrays(values=ENGAGEMENT, starts=(0, 3), **extra):
    """What metrics.keep=mean writes for the same runs: the mean run and per-run sums over segments."""
    bounds = [*starts, values.shape[1]]
    sums = np.concatenate([values[:, a:b].sum(1) for a, b in zip(bounds[:-1], bounds[1:])])
    counts = np.concatenate([np.full(len(values), b - a) for a, b in zip(bounds[:-1], bounds[1:])])
    return {"engagement": values.mean(0, keepdims=True), "engagement_segment_sum": sums,
            "engagement_segment_count": counts, "segment_start": np.array(starts), "optimal_action": ACTION,
            "optimal_param": PARAM, **extra}


def test_full_arrays_give_the_mean_of_per_run_means_and_their_sd_overall_and_per_phase():
    out = summarize(full_arrays(), steps_done=6, runs=3)
    per_run = np.array([3.5, 5.0, 2.0])  # by hand
    assert (out["runs"], out["steps_done"], out["metric"]) == (3, 6, "engagement")
    assert out["mean_engagement"] == pytest.approx(per_run.mean())
    assert out["sd_engagement_over_runs"] == pytest.approx(math.sqrt(((per_run - per_run.mean()) ** 2).mean()))
    first, second = out["phases"]
    assert (first["start"], first["stop"], first["action"], first["param"]) == (0, 3, "a1", -50.0)
    assert (second["start"], second["stop"], second["action"], second["param"]) == (3, 6, "a3", 50.0)
    assert first["mean_engagement"] == pytest.approx((6 + 6 + 3) / 9)
    assert first["sd_engagement_over_runs"] == pytest.approx(np.std([2.0, 2.0, 1.0]))
    assert second["mean_engagement"] == pytest.approx((15 + 24 + 9) / 9)
    assert second["sd_engagement_over_runs"] == pytest.approx(np.std([5.0, 8.0, 3.0]))
    assert "sweep" not in out and "contexts" not in out and "episodes" not in out


def test_keep_mean_arrays_give_the_same_numbers_as_every_run_kept():
    full, mean = summarize(full_arrays(), 6, 3), summarize(mean_arrays(), 6, 3)
    assert mean["runs"] == 3, "the [1, T] mean run was counted as one run"
    assert mean.keys() == full.keys()
    for key in ("mean_engagement", "sd_engagement_over_runs"):
        assert mean[key] == pytest.approx(full[key])
    for a, b in zip(mean["phases"], full["phases"]):
        assert a == pytest.approx(b)
    assert mean["sd_engagement_over_runs"] > 0


def test_run_count_reads_r_from_the_segment_sums_not_from_the_mean_run():
    assert run_count(full_arrays(), "engagement") == 3
    assert run_count(mean_arrays(), "engagement") == 3
    assert full_arrays()["engagement"].shape[0] == 3 and mean_arrays()["engagement"].shape[0] == 1


def test_episodic_runs_report_episode_returns_ignoring_the_steps_between_episode_ends():
    nan = math.nan
    returns = np.array([[nan, 2.0, nan, nan, nan, 4.0, nan, nan, nan, nan, nan, 6.0],
                        [nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan],
                        [nan, nan, -1.0, nan, nan, nan, nan, nan, nan, nan, nan, nan]])
    lengths = np.where(np.isfinite(returns), 3, 0)
    lengths[0, 1], lengths[0, 5] = 2, 4  # lengths 2, 4, 3, 3: the mean is 3, the extremes are not
    out = summarize({"reward": np.zeros((3, 12)), "episode_return": returns, "episode_length": lengths}, 12, 3)
    assert headline(out) == ("episode_return", pytest.approx(np.mean([4.0, -1.0])))  # run 1 ended no episode
    assert out["sd_episode_return_over_runs"] == pytest.approx(2.5)
    assert out["episodes"] == 4
    assert out["mean_episode_return_last_tenth"] == pytest.approx(6.0)  # the last 12 // 10 = 1 step
    assert out["mean_episode_length"] == 3.0
    assert out["runs"] == 3 and "phases" not in out


def test_multi_context_runs_add_the_mean_per_context_with_its_sd_over_runs():
    contexts = np.array([[0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 1, 1], [1, 1, 1, 1, 1, 1]])
    out = summarize({"engagement": ENGAGEMENT, "context": contexts}, 6, 3)
    c0, c1 = out["contexts"]
    assert (c0["context"], c0["steps"], c1["steps"]) == (0, 5, 13)
    assert c0["mean_engagement"] == pytest.approx((1 + 2 + 3 + 2 + 2) / 5)
    assert c0["sd_engagement_over_runs"] == pytest.approx(np.std([2.0, 2.0]))  # run 2 never saw context 0
    assert c1["mean_engagement"] == pytest.approx((15 + 26 + 12) / 13)
    assert c1["sd_engagement_over_runs"] == pytest.approx(np.std([5.0, 6.5, 2.0]))


@pytest.mark.parametrize("arrays", [full_arrays, mean_arrays], ids=["keep=all", "keep=mean"])
def test_a_run_axis_sweep_is_grouped_by_its_values_best_first(arrays):
    out = summarize(arrays(**{"sweep_explorer.sigma": np.array([5.0, 19.0, 5.0])}), 6, 3)
    best, other = out["sweep"]
    assert (best["values"], best["runs"]) == ({"explorer.sigma": 19.0}, 1)
    assert (best["mean_engagement"], best["sd_engagement_over_runs"]) == pytest.approx((5.0, 0.0))
    assert other["values"] == {"explorer.sigma": 5.0} and other["runs"] == 2
    assert other["mean_engagement"] == pytest.approx(2.75) and other["sd_engagement_over_runs"] == pytest.approx(0.75)


def test_no_step_recorded_reports_the_configured_runs_and_a_nan_headline():
    assert summarize({"engagement": np.zeros((1, 0))}, 0, runs=7) == {"runs": 7, "steps_done": 0,
                                                                      "metric": "engagement"}
    assert summarize({}, 0, runs=7) == {"runs": 7, "steps_done": 0, "metric": "reward"}  # nothing recorded at all
    metric, value = headline(summarize({}, 0, runs=7))
    assert metric == "reward" and math.isnan(value)


def test_the_headline_metric_is_engagement_then_episode_return_then_reward():
    assert headline_metric({"reward": 0, "episode_return": 0, "engagement": 0}) == "engagement"
    assert headline_metric({"reward": 0, "episode_return": 0}) == "episode_return"
    assert headline_metric({"reward": 0}) == "reward"
    assert summary.HEADLINE == ("engagement", "episode_return", "reward")
    assert headline({"metric": "reward", "mean_reward": 0.25, "mean_engagement": 9.0}) == ("reward", 0.25)


def test_pooled_jobs_equal_one_job_of_all_their_runs_in_either_keep_mode():
    bounds = [0, 3, 6]
    whole = per_run_means(full_arrays(), "engagement", bounds)
    parts = pool([per_run_means(mean_arrays(ENGAGEMENT[:1]), "engagement", bounds),
                  per_run_means({"engagement": ENGAGEMENT[1:]}, "engagement", bounds)])
    np.testing.assert_allclose(parts.per_run, whole.per_run)
    for a, b in zip(parts.per_phase, whole.per_phase):
        np.testing.assert_allclose(a, b)
    assert parts.phase_mean == pytest.approx(whole.phase_mean)
    assert (parts.finite, parts.phase_count) == (whole.finite, whole.phase_count) == (18, (9, 9))


def test_summary_imports_numpy_alone_besides_the_standard_library():
    tree = ast.parse((ROOT / "torchparam" / "summary.py").read_text())
    nodes = list(ast.walk(tree))
    names = {alias.name.split(".")[0] for node in nodes if isinstance(node, ast.Import) for alias in node.names}
    names |= {node.module.split(".")[0] for node in nodes if isinstance(node, ast.ImportFrom) and node.module}
    assert names - set(sys.stdlib_module_names) == {"numpy"}


def test_summarize_of_a_keep_mean_run_s_metrics_equals_its_summary_json(tmp_path):
    cmd = [sys.executable, "-m", "torchparam.run", "runs=3", "steps=80", "env.switch_period=40", "metrics.keep=mean",
           "figure=false", "checkpoint=false", "progress=false", f"hydra.run.dir={tmp_path}"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    written = json.loads((tmp_path / "summary.json").read_text())
    with np.load(tmp_path / "metrics.npz") as data:
        arrays = dict(data)
    expected = {k: v for k, v in written.items() if k not in ("status", "config", "code")}
    assert summarize(arrays, written["steps_done"], written["config"]["runs"]) == expected
    assert len(expected["phases"]) == 2 and expected["runs"] == 3
