"""The TensorBoard writer: which steps it writes, under which tags, with which values (read back from disk)."""

import subprocess
import sys

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from torchparam.dashboard import Dashboard, sampled_steps, tag_of


def read_scalars(log_dir) -> dict[str, tuple[list[int], np.ndarray]]:
    """Every scalar tag of a tb/ folder: its steps and values, all of them (``size_guidance`` 0)."""
    acc = EventAccumulator(str(log_dir), size_guidance={"scalars": 0})
    acc.Reload()
    out = {}
    for tag in acc.Tags()["scalars"]:
        events = acc.Scalars(tag)
        out[tag] = ([e.step for e in events], np.array([e.value for e in events]))
    return out


def arrays(runs=4, steps=500, seed=0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"engagement": rng.random((runs, steps)).astype(np.float32),
            "theta": rng.normal(size=(runs, steps, 6)).astype(np.float32),
            "action": rng.integers(0, 6, size=(runs, steps))}


def test_sampled_steps_are_evenly_spaced_and_end_at_the_last_step():
    steps = sampled_steps(5000, 1000)
    assert len(steps) == 1000 and steps[0] == 0 and steps[-1] == 4999
    gaps = np.diff(steps)
    assert gaps.min() >= 4 and gaps.max() <= 6  # 4999 / 999 = 5.004, rounded
    assert len(sampled_steps(1001, 1000)) == 1000 and sampled_steps(1001, 1000)[-1] == 1000
    assert sampled_steps(300, 1000).tolist() == list(range(300))  # fewer steps than points: all of them
    assert sampled_steps(300, 1).tolist() == [299]
    assert sampled_steps(300, 0).tolist() == list(range(300)) == sampled_steps(300, None).tolist()


def test_points_per_tag_are_capped_and_include_the_last_step(tmp_path):
    data = arrays(steps=2500)
    dash = Dashboard(tmp_path, 6, steps=2500, points=100)
    dash.write(data, 2500)
    dash.close()
    scalars = read_scalars(tmp_path)
    steps, _ = scalars["env/engagement"]
    assert len(steps) == 100 and steps[0] == 0 and steps[-1] == 2499
    assert steps == sampled_steps(2500, 100).tolist()
    assert {f"agent/theta/a{k}" for k in range(1, 7)} <= set(scalars)
    assert all(len(s) == 100 for s, _ in scalars.values())
    assert not any(tag.startswith("action") for tag in scalars)  # integer arrays are not means


def test_incremental_writes_give_the_same_steps_as_one_write(tmp_path):
    data = arrays(steps=2500)
    once = Dashboard(tmp_path / "once", 6, steps=2500, points=100)
    once.write(data, 2500)
    once.close()
    parts = Dashboard(tmp_path / "parts", 6, steps=2500, points=100)
    for upto in (1, 333, 1000, 1001, 2400, 2500):
        parts.write({k: v[:, :upto] for k, v in data.items()}, upto)
    parts.close()
    a, b = read_scalars(tmp_path / "once"), read_scalars(tmp_path / "parts")
    assert a.keys() == b.keys()
    for tag in a:
        assert a[tag][0] == b[tag][0]
        np.testing.assert_array_equal(a[tag][1], b[tag][1])


def test_every_step_mode_writes_every_step(tmp_path):
    data = arrays(steps=1200)
    for name, dash in {"zero": Dashboard(tmp_path / "zero", 6, steps=1200, points=0),
                       "unknown": Dashboard(tmp_path / "unknown", 6)}.items():  # the old signature
        dash.write({k: v[:, :700] for k, v in data.items()}, 700)
        dash.write(data, 1200)
        dash.close()
        steps, _ = read_scalars(tmp_path / name)["env/engagement"]
        assert steps == list(range(1200)), name


def test_bulk_event_values_equal_the_per_step_means_over_runs(tmp_path):
    data = arrays(runs=5, steps=3000)
    dash = Dashboard(tmp_path, 6, steps=3000)
    dash.write(data, 3000)
    dash.close()
    scalars = read_scalars(tmp_path)
    steps, values = scalars["env/engagement"]
    assert len(steps) == 1000
    np.testing.assert_allclose(values, data["engagement"].mean(0)[steps], rtol=1e-6)  # float32 on disk
    steps, values = scalars["agent/theta/a3"]
    np.testing.assert_allclose(values, data["theta"][:, :, 2].mean(0)[steps], rtol=1e-5, atol=1e-6)


def test_steps_where_no_episode_ended_stay_nan(tmp_path):
    ret = np.full((3, 10), np.nan)
    ret[0, 4], ret[1, 4], ret[2, 9] = 1.0, 3.0, 5.0
    dash = Dashboard(tmp_path, 6, steps=10)
    dash.write({"episode_return": ret}, 10)
    dash.close()
    steps, values = read_scalars(tmp_path)["episode/return"]
    assert steps == list(range(10))
    assert values[4] == 2.0 and values[9] == 5.0
    assert np.isnan(np.delete(values, [4, 9])).all()


def test_tags_mapping_restores_slashes_the_underscore_rule_would_misplace(tmp_path):
    assert tag_of("my_expl_x") == "my/expl_x"  # the fallback: the first underscore is the slash
    assert tag_of("engagement") == "env/engagement" and tag_of("meta_r_short") == "meta/r_short"
    stats = ["my_expl/x", "meta/r_short"]
    dash = Dashboard(tmp_path, 6, steps=20, tags={name.replace("/", "_"): name for name in stats})
    assert dash.tag_of("my_expl_x") == "my_expl/x" and dash.tag_of("other_thing") == "other/thing"
    dash.write({"my_expl_x": np.ones((2, 20)), "meta_r_short": np.zeros((2, 20)), "other_thing": np.ones((2, 20))}, 20)
    dash.close()
    assert {"my_expl/x", "meta/r_short", "other/thing"} <= set(read_scalars(tmp_path))


def test_write_past_the_announced_steps_says_so(tmp_path):
    dash = Dashboard(tmp_path, 6, steps=10)
    with pytest.raises(ValueError, match="upto must be <= steps=10.*got 11"):
        dash.write({"engagement": np.ones((2, 11))}, 11)
    dash.close()


def test_layout_config_and_hparams_are_still_written(tmp_path):
    dash = Dashboard(tmp_path, 6, steps=50)
    dash.add_config("runs: 2")
    dash.write(arrays(steps=50), 50)
    dash.add_hparams({"seed": 0}, {"summary/mean_engagement": 6.0})
    dash.close()
    acc = EventAccumulator(str(tmp_path), size_guidance={"scalars": 0, "tensors": 0})
    acc.Reload()
    assert "custom_scalars__config__" in acc.Tags()["tensors"]
    assert "config/text_summary" in acc.Tags()["tensors"]
    assert [e.step for e in acc.Scalars("summary/mean_engagement")] == [50]


def test_importing_dashboard_and_plots_loads_neither_tensorboard_nor_matplotlib():
    code = ("import sys, torchparam.dashboard, torchparam.plots; "
            "print(sorted(m for m in ('tensorboard', 'torch.utils.tensorboard', 'matplotlib') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"
