"""examples/train_deep.py runs end to end (a 160-step smoke run) and writes its results."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_train_deep_smoke_run_writes_results(tmp_path):
    out = tmp_path / "deep.json"
    args = ["--runs", "2", "--steps", "160", "--learning-starts", "32", "--batch-size", "16", "--hidden", "16",
            "--actor-hidden", "16", "--eval-every", "80", "--eval-episodes", "1", "--final-episodes", "2",
            "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, "examples/train_deep.py", *args], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "env steps/s" in res.stdout
    summary = json.loads(out.read_text())
    assert len(summary["final_greedy_return_per_run"]) == 2
    assert all(0.0 <= r <= 1.0 + 1e-6 for r in summary["final_greedy_return_per_run"])
    assert [point[0] for point in summary["curve"]] == [80, 160]
    assert summary["env_steps_per_s"] > 0
