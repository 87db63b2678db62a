"""The benchmark's end-to-end row: the whole CLI in a child process, measured whole (timings are never asserted)."""

import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
E2E_FIELDS = {"explorer", "preset", "runs", "steps", "device", "wall_s", "agent_steps_per_s", "peak_rss_mb",
              "child_cpu_s", "bytes_written", "metrics_npz_bytes", "bytes_written_per_metrics_npz",
              "step_loop_agent_steps_per_s", "e2e_vs_step_loop"}


def test_e2e_row_records_wall_time_memory_bytes_and_the_step_loop_ratio(tmp_path):
    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, "-m", "torchparam.bench", "--e2e", "--e2e-runs", "5", "--e2e-steps", "200",
                          "--steps", "30", "--rounds", "1", "--json", str(out)], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    assert "e2e" in res.stdout and "tcds_meta" in res.stdout
    loop, e2e = json.loads(out.read_text())
    assert (loop["explorer"], loop["preset"], loop["runs"], loop["steps"]) == ("preset", "tcds_meta", 5, 30)
    assert loop["agent_steps_per_s"] > 0
    assert E2E_FIELDS <= set(e2e)
    assert (e2e["explorer"], e2e["preset"], e2e["runs"], e2e["steps"]) == ("e2e", "tcds_meta", 5, 200)
    assert e2e["wall_s"] > 0 and e2e["child_cpu_s"] > 0
    assert math.isclose(e2e["agent_steps_per_s"], 5 * 200 / e2e["wall_s"], rel_tol=0.01)  # wall_s is rounded
    assert 50 < e2e["peak_rss_mb"] < 4000  # the child's (python + torch), not the benchmark's own
    assert e2e["metrics_npz_bytes"] > 5 * 200 * 4  # at least the float32 engagement [5, 200]
    assert e2e["bytes_written"] > e2e["metrics_npz_bytes"]  # plus TensorBoard, summary, config, checkpoint
    assert math.isclose(e2e["bytes_written_per_metrics_npz"], e2e["bytes_written"] / e2e["metrics_npz_bytes"],
                        rel_tol=1e-3)
    assert e2e["step_loop_agent_steps_per_s"] == loop["agent_steps_per_s"]
    assert math.isclose(e2e["e2e_vs_step_loop"], e2e["agent_steps_per_s"] / loop["agent_steps_per_s"])
