"""Grids on the run axis: each combination gets its own block of runs, in one process."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchparam import sweep
from torchparam.errors import ConfigError
from torchparam.explore import FixedExplorer

ROOT = Path(__file__).resolve().parents[1]


def test_combinations_are_row_major():
    assert sweep.combinations({"a": [1, 2], "b": [3, 4]}) == [
        {"a": 1, "b": 3}, {"a": 1, "b": 4}, {"a": 2, "b": 3}, {"a": 2, "b": 4}]
    assert sweep.combinations({}) == [{}]
    with pytest.raises(ConfigError, match=r"sweep.a must be a non-empty list"):
        sweep.combinations({"a": []})


def test_apply_gives_each_block_of_runs_its_values():
    ex = FixedExplorer(6, 3, 1)
    combos = sweep.combinations({"explorer.sigma": [5.0, 10.0, 19.0]})
    out = sweep.apply({"explorer": ex}, combos, 2)
    assert ex.sigma.tolist() == [5.0, 5.0, 10.0, 10.0, 19.0, 19.0]
    assert out["sweep_explorer.sigma"].tolist() == ex.sigma.tolist()
    not_declared = r"sweep.explorer.width: not a per-run hyper-parameter; .* \['beta', 'sigma'\]"
    with pytest.raises(ConfigError, match=not_declared):
        sweep.apply({"explorer": ex}, sweep.combinations({"explorer.width": [1.0, 2.0, 3.0]}), 2)


def test_cli_sweep_runs_every_combination_and_summarises_each(tmp_path):
    res = subprocess.run([sys.executable, "-m", "torchparam.run", "+sweep.explorer.sigma=[2,40]", "runs=3",
                          "steps=300", "figure=false", "env.schedule=[[0,a1,0]]", "agent.alpha_q=0.3",
                          f"hydra.run.dir={tmp_path}"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    d = np.load(tmp_path / "metrics.npz")
    assert d["engagement"].shape == (6, 300) and d["sweep_explorer.sigma"].tolist() == [2.0] * 3 + [40.0] * 3
    assert np.all(d["sigma"][:3] == 2.0) and np.all(d["sigma"][3:] == 40.0)
    s = json.loads((tmp_path / "summary.json").read_text())
    rows = {row["values"]["explorer.sigma"]: row for row in s["sweep"]}
    assert len(s["sweep"]) == 2 and rows[2.0]["runs"] == rows[40.0]["runs"] == 3
    assert rows[2.0]["mean_engagement"] == pytest.approx(d["engagement"][:3].mean(), rel=1e-5)
    assert rows[40.0]["mean_engagement"] == pytest.approx(d["engagement"][3:].mean(), rel=1e-5)
    # theta starts at the optimal parameter 0: a narrow width keeps engagement high, a wide one cannot
    assert rows[2.0]["mean_engagement"] > rows[40.0]["mean_engagement"] + 1.0


def test_runs_of_a_sweep_draw_independent_noise():
    """Two combinations of the same value: their blocks of runs must not repeat each other's draws."""
    ex = FixedExplorer(4, 1, 1, sigma=1.0)
    sweep.apply({"explorer": ex}, sweep.combinations({"explorer.sigma": [5.0, 5.0]}), 2)
    theta = torch.zeros(4, 1, 1)
    from torchparam.spaces import ParamActionSpace

    d = ex.act(torch.ones(4, 1), torch.zeros(4, 1), theta, ParamActionSpace.uniform(1, 1, -100, 100),
               torch.Generator().manual_seed(0))
    p = d.action.param[:, 0]
    assert ex.sigma.tolist() == [5.0] * 4 and len(set(p.tolist())) == 4 and not torch.equal(p[:2], p[2:])
