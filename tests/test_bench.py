"""The benchmark runs end to end, and the modes it measures keep their promises (timings are never asserted)."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

import torchparam.run  # noqa: F401  (registers the schemas and resolvers)
from torchparam.app import run_experiment

ROOT = Path(__file__).resolve().parents[1]
FIELDS = {"explorer", "runs", "steps", "device", "agent_steps_per_s", "peak_rss_mb"}


def bench(*args):
    return subprocess.run([sys.executable, "-m", "torchparam.bench", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)


def test_bench_prints_a_table_and_writes_a_record_per_row(tmp_path):
    out = tmp_path / "bench.json"
    res = bench("--quick", "--runs", "1,10", "--explorers", "fixed", "--steps", "30", "--rounds", "2",
                "--json", str(out))
    assert res.returncode == 0, res.stderr
    assert "agent-steps/s" in res.stdout and "reference" in res.stdout
    records = json.loads(out.read_text())
    assert [(r["explorer"], r["runs"]) for r in records] == [("reference", 1), ("fixed", 1), ("fixed", 10)]
    for rec in records:
        assert FIELDS <= set(rec) and rec["device"] == "cpu"
        assert rec["agent_steps_per_s"] > 0 and rec["peak_rss_mb"] > 0
    one_run = records[1]  # measured side by side with the reference, in one process
    assert one_run["reference_agent_steps_per_s"] > 0 and one_run["speedup_vs_reference"] > 0


def test_bench_measures_the_mean_metrics_mode(tmp_path):
    out = tmp_path / "bench.json"
    res = bench("--no-reference", "--runs", "10", "--explorers", "kalman", "--steps", "30", "--rounds", "1",
                "--metrics", "mean", "--json", str(out))
    assert res.returncode == 0, res.stderr
    (rec,) = json.loads(out.read_text())
    assert rec["explorer"] == "kalman" and rec["metrics"] == "mean" and rec["agent_steps_per_s"] > 0


def test_bench_times_the_deep_learners_updates(tmp_path):
    out = tmp_path / "bench.json"
    res = bench("--deep", "--runs", "2", "--steps", "3", "--json", str(out))
    assert res.returncode == 0, res.stderr
    records = json.loads(out.read_text())
    assert [(r["explorer"], r["runs"]) for r in records] == [("deep-goal", 2), ("deep-platform", 2)]
    for rec in records:
        assert rec["ms_per_update"] > 0 and rec["agent_steps_per_s"] == pytest.approx(2e3 / rec["ms_per_update"])
    assert "ms per update" in res.stdout


def test_bench_times_the_simulators_alone(tmp_path):
    out = tmp_path / "bench.json"
    res = bench("--envs", "--runs", "2", "--steps", "3", "--json", str(out))
    assert res.returncode == 0, res.stderr
    records = json.loads(out.read_text())
    assert [(r["explorer"], r["runs"]) for r in records] == [("env-platform", 2), ("env-goal", 2)]
    for rec in records:
        assert rec["steps_per_s"] > 0 and rec["agent_steps_per_s"] == pytest.approx(rec["runs"] * rec["steps_per_s"])
        assert rec["substeps_per_s"] >= rec["agent_steps_per_s"]  # every executed macro step has a sub-step or more
    assert "sub-steps/s" in res.stdout


def _stand_in_rows(monkeypatch, row):
    """Stand ``row(explorer, runs)`` in for every row's process; the commands asked for are kept in order."""
    from torchparam import bench as module

    asked, real_run = [], subprocess.run

    def fake_run(cmd, **kwargs):
        if "--explorer" not in cmd:  # not a row (platform.processor() runs uname)
            return real_run(cmd, **kwargs)
        explorer, runs = cmd[cmd.index("--explorer") + 1], int(cmd[cmd.index("--runs") + 1])
        asked.append((explorer, runs))
        return row(explorer, runs)

    monkeypatch.setattr(module.subprocess, "run", fake_run)
    return module, asked


def _failed_row(explorer, runs):
    return subprocess.CompletedProcess([], 1, "", "stood in")


@pytest.mark.parametrize("table, prefix", [("--deep", "deep-"), ("--envs", "env-")])
def test_the_deep_and_simulator_tables_hold_only_their_rows(monkeypatch, capsys, table, prefix):
    # without --runs too (the full default table's end-to-end rows are not theirs); each row's process is
    # stood in for by a failure, so only the rows asked for are read from the commands
    module, asked = _stand_in_rows(monkeypatch, _failed_row)
    assert module.main([table]) == 1
    tasks = module.DEEP_TASKS if table == "--deep" else module.ENV_TASKS
    assert [explorer for explorer, _ in asked] == \
        [f"{prefix}{task}" for task in tasks for _ in (1, 3, 10) if table == "--deep"] + \
        [f"{prefix}{task}" for task in tasks for _ in (1, 10, 100) if table == "--envs"]
    assert "failed: stood in" in capsys.readouterr().out


def test_tasks_pick_the_rows_of_the_deep_and_simulator_tables(monkeypatch):
    module, asked = _stand_in_rows(monkeypatch, _failed_row)
    assert module.main(["--envs", "--tasks", "platform", "--runs", "1,1000"]) == 1
    assert module.main(["--deep", "--tasks", "goal"]) == 1
    assert asked == [("env-platform", 1), ("env-platform", 1000), ("deep-goal", 1), ("deep-goal", 3), ("deep-goal", 10)]


@pytest.mark.parametrize("args, message", [
    (["--envs", "--tasks", "soccer"], "--tasks: expected some of platform,goal, got 'soccer'"),
    (["--deep", "--tasks", ","], "--tasks: expected some of goal,platform, got ','"),
    (["--tasks", "platform"], "--tasks picks rows of --deep or --envs"),
])
def test_bench_refuses_tasks_it_has_no_rows_for(args, message):
    res = bench(*args)
    assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr


def test_the_json_table_keeps_the_rows_measured_before_a_stop(monkeypatch, tmp_path):
    # the table is written after every row, so a table killed part-way (a time limit) keeps what it measured
    record = {"explorer": "env-platform", "steps": 5, "agent_steps_per_s": 10.0, "peak_rss_mb": 1.0,
              "load_avg_1min": 0.0, "steps_per_s": 10.0, "substeps_per_s": 100.0, "device": "cpu"}

    def row(explorer, runs):
        if runs > 1:
            raise KeyboardInterrupt  # the stop, during the second row
        return subprocess.CompletedProcess([], 0, json.dumps({**record, "runs": runs}) + "\n", "")

    module, asked = _stand_in_rows(monkeypatch, row)
    out = tmp_path / "table.json"
    with pytest.raises(KeyboardInterrupt):
        module.main(["--envs", "--tasks", "platform", "--runs", "1,10", "--json", str(out)])
    assert asked == [("env-platform", 1), ("env-platform", 10)]
    assert json.loads(out.read_text()) == [{**record, "runs": 1}]
    assert [p.name for p in tmp_path.iterdir()] == ["table.json"]  # no temporary file left


def test_bench_refuses_the_deep_and_the_simulator_tables_together():
    res = bench("--deep", "--envs")
    assert res.returncode == 2 and "--deep and --envs" in res.stderr


def test_bench_refuses_an_unknown_preset():
    res = bench("--e2e", "--preset", "fig1dd")
    assert res.returncode == 2 and "experiment=fig1dd names no recipe" in res.stderr and "Traceback" not in res.stderr


def test_bench_refuses_cuda_without_a_gpu():
    if torch.cuda.is_available():
        pytest.skip("a GPU is present")
    res = bench("--device", "cuda", "--quick")
    assert res.returncode == 2 and "sees no CUDA device" in res.stderr


def run(tmp_path, name, *overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["runs=7", "steps=300", "seed=4", "figure=false", "checkpoint=false",
                                           "env.switch_period=100", *overrides])
    return run_experiment(cfg, tmp_path / name), tmp_path / name


@pytest.mark.parametrize("explorer", ["fixed", "meta", "kalman"])
def test_mean_metrics_keep_the_summary_of_all_metrics(tmp_path, explorer):
    full, _ = run(tmp_path, "all", f"explorer={explorer}")
    mean, out = run(tmp_path, "mean", f"explorer={explorer}", "metrics.keep=mean")
    assert mean["runs"] == full["runs"] == 7
    assert mean["mean_engagement"] == pytest.approx(full["mean_engagement"], rel=1e-6)
    assert mean["sd_engagement_over_runs"] == pytest.approx(full["sd_engagement_over_runs"], rel=1e-5, abs=1e-6)
    assert len(mean["phases"]) == len(full["phases"]) == 3
    for a, b in zip(mean["phases"], full["phases"]):
        assert (a["start"], a["stop"]) == (b["start"], b["stop"])
        assert a["mean_engagement"] == pytest.approx(b["mean_engagement"], rel=1e-6)
        assert a["sd_engagement_over_runs"] == pytest.approx(b["sd_engagement_over_runs"], rel=1e-5, abs=1e-6)
    d, e = np.load(out / "metrics.npz"), np.load(tmp_path / "all" / "metrics.npz")
    assert d["engagement"].shape == (1, 300) and d["theta"].shape == (1, 300, 6)
    assert np.allclose(d["engagement"][0], e["engagement"].mean(0), atol=1e-5)
    q50 = np.quantile(e["engagement"], 0.5, axis=0)
    assert np.allclose(d["engagement_q50"][0], q50, atol=1e-5)


def build(*overrides):
    from torchparam.app import build_experiment

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["runs=3", "steps=40", "seed=2", *overrides])
    return build_experiment(cfg)


def test_compile_must_divide_the_steps_at_which_the_loop_writes():
    from torchparam.errors import ConfigError

    with pytest.raises(ConfigError, match="compile=16 must divide flush_every=1000"):
        build("compile=16")


@pytest.mark.slow
@pytest.mark.parametrize("explorer", ["fixed", "kalman"])
def test_compiled_steps_draw_like_eager_steps_and_agree_with_them(explorer):
    eager, compiled = build(f"explorer={explorer}"), build(f"explorer={explorer}", "compile=8")
    while eager.t < 40:
        eager.step()
    while compiled.t < 40:
        compiled.step()
    a, b = eager.recorder.arrays(), compiled.recorder.arrays()
    assert sorted(a) == sorted(b)
    assert np.array_equal(a["action"], b["action"])  # the same random numbers, in the same order
    assert torch.equal(eager.generator.get_state(), compiled.generator.get_state())
    for key in ("engagement", "theta", "q", "value", "prob"):
        assert np.allclose(a[key], b[key], rtol=1e-4, atol=1e-4), key  # fused arithmetic: the last bits differ


def cli(*overrides):
    return subprocess.run([sys.executable, "-m", "torchparam.run", *overrides], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


GPU_SCRIPT = ROOT / ".ci" / "gpu"


def test_the_gpu_script_runs_test_files_that_exist():
    named = re.findall(r"tests/\S+\.py", GPU_SCRIPT.read_text())
    assert named and all((ROOT / name).is_file() for name in named)


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is present")
def test_the_gpu_script_stops_after_its_first_stage_without_a_device(tmp_path):
    # with no CUDA device it must say so and stop before installing, testing or benchmarking anything
    env = dict(os.environ, OUT=str(tmp_path), PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    res = subprocess.run(["bash", str(GPU_SCRIPT)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 1 and "torch sees no CUDA device" in res.stdout and "= device: exit 1" in res.stdout
    assert [p.name for p in tmp_path.iterdir()] == ["device.log"]


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is present")
def test_cli_refuses_cuda_without_a_gpu_naming_the_key(tmp_path):
    res = cli("device=cuda", "steps=5", f"hydra.run.dir={tmp_path}")
    assert res.returncode != 0 and "Traceback" not in res.stderr
    assert "device='cuda' was asked for, but this torch build sees no CUDA device" in res.stderr


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("explorer", ["fixed", "meta", "kalman"])
def test_cli_runs_end_to_end_on_cuda(tmp_path, explorer):
    res = cli("device=cuda", f"explorer={explorer}", "runs=16", "steps=200", "env.switch_period=100",
              f"hydra.run.dir={tmp_path}")
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["runs"] == 16 and 0.0 <= summary["mean_engagement"] <= 10.0
    assert np.load(tmp_path / "metrics.npz")["engagement"].shape == (16, 200)


@pytest.mark.parametrize("flush", [True, False])
def test_flush_denormal_is_set_by_the_config(flush):
    build(f"flush_denormal={str(flush).lower()}")
    subnormal = torch.tensor([1e-39])
    assert (subnormal * 1.0).item() == (0.0 if flush else pytest.approx(1e-39, rel=1e-3))


def test_flushing_subnormals_changes_no_action_of_a_meta_run():
    arrays = []
    for flush in ("true", "false"):
        exp = build("explorer=meta", "runs=64", "steps=400", f"flush_denormal={flush}")
        while exp.t < exp.steps:
            exp.step()
        arrays.append(exp.recorder.arrays())
    a, b = arrays
    def subnormals(p):
        return int(((p > 0) & (p < np.finfo(np.float32).tiny)).sum())

    assert subnormals(b["prob"]) > 1000 > 100 * subnormals(a["prob"])  # kept / flushed (exp's bit tricks leave a few)
    assert np.array_equal(a["action"], b["action"])
    for key in ("engagement", "theta", "q", "value", "sigma", "beta"):
        assert np.allclose(a[key], b[key], rtol=0, atol=1e-30), key


def test_stepping_past_the_last_step_says_so():
    exp = build("steps=2")
    exp.step()
    exp.step()
    with pytest.raises(RuntimeError, match="all 2 steps are done"):
        exp.step()


def test_metrics_drop_keeps_the_summary_and_skips_the_figure(tmp_path):
    dropped = ["theta", "prob", "q", "ktd_q", "ktd_cov_diag", "ktd_sigma"]
    full, _ = run(tmp_path, "all", "explorer=kalman", "figure=true")
    slim, out = run(tmp_path, "slim", "explorer=kalman", "figure=true", f"metrics.drop=[{','.join(dropped)}]")
    assert slim == full
    kept = np.load(out / "metrics.npz").files
    assert not set(dropped) & set(kept) and {"engagement", "reward", "action", "sigma"} <= set(kept)
    assert (tmp_path / "all" / "figures" / "run.png").is_file() and not (out / "figures" / "run.png").exists()


@pytest.mark.parametrize("drop, message", [
    ("[thetaa]", "metrics.drop: ['thetaa'] are not among the per-run quantities of this run: ['action', "),
    ("[reward]", "metrics.drop cannot drop ['reward']: the summary is computed from them"),
])
def test_metrics_drop_refuses_unknown_and_needed_names(tmp_path, drop, message):
    res = cli(f"metrics.drop={drop}", "steps=5", f"hydra.run.dir={tmp_path}")
    assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr
