"""The recorder: chunked writes, its two storages, the finite guard's search, and metrics.npz on disk."""

import errno
import zipfile

import numpy as np
import pytest
import torch

from torchparam import recorder as recorder_module
from torchparam.errors import ConfigError, OutputError
from torchparam.recorder import FullStorage, MeanStorage, Recorder, save_npz


def test_recorder_writes_chunks_that_read_back_in_run_major_layout():
    rec = Recorder(runs=3, steps=10, chunk=4)
    for t in range(7):
        rec.record(t, {"x": torch.full((3,), float(t)), "v": torch.arange(6.0).view(3, 2) + t})
        rec.record_shared(t, {"s": t * 0.5})
    arrays = rec.arrays(7)
    assert arrays["x"].shape == (3, 7) and arrays["v"].shape == (3, 7, 2) and arrays["s"].shape == (7,)
    assert arrays["x"][2].tolist() == list(range(7)) and arrays["v"][1, 3].tolist() == [5.0, 6.0]
    assert rec.buffers["x"].shape == (3, 10) and torch.isnan(rec.buffers["x"][:, 7:]).all()


def test_recorder_refuses_a_value_written_in_place_before_it_was_saved():
    rec = Recorder(runs=2, steps=10, chunk=8)
    value = torch.zeros(2)
    rec.record(0, {"x": value})
    value.add_(1.0)  # the recorder keeps references until its chunk is written
    with pytest.raises(RuntimeError, match="'x' of step 0 was written in place"):
        rec.flush()


@pytest.mark.parametrize("bad, first", [
    ({4: {"a": [1, 2], "b": [0]}, 5: {"a": [0]}}, ("a", 1, 4)),  # step 4: a before b, run 1 before run 2
    ({2: {"b": [2]}, 4: {"a": [0]}}, ("b", 2, 2)),  # the earliest step wins over the watch order
])
def test_recorder_finds_the_first_non_finite_value_by_step_then_order_then_run(bad, first):
    rec = Recorder(runs=3, steps=10, chunk=16)
    rec.watch = ("a", "b")
    for t in range(6):
        a, b = torch.zeros(3), torch.zeros(3, 2)
        for run in bad.get(t, {}).get("a", []):
            a[run] = float("nan")
        for run in bad.get(t, {}).get("b", []):
            b[run, 1] = float("inf")
        rec.record(t, {"a": a, "b": b})
    rec.flush()
    assert tuple(rec.non_finite) == first


@pytest.mark.parametrize("chunked", [False, True])
def test_the_finite_guard_watches_action_probabilities_of_shape_runs_by_actions(chunked):
    rec = Recorder(runs=4, steps=10, chunk=8)
    rec.watch = ("reward", "prob")
    probs = torch.full((6, 4, 3), 1 / 3)
    probs[3, 2, 1] = float("nan")  # step 3, run 2
    values = {"reward": torch.zeros(6, 4), "prob": probs}
    if chunked:
        rec.record_chunk(0, values)
    else:
        for t in range(6):
            rec.record(t, {k: v[t].clone() for k, v in values.items()})
        rec.flush()
    assert tuple(rec.non_finite) == ("prob", 2, 3)


def test_the_keep_mode_chooses_the_storage_once():
    assert isinstance(Recorder(2, 5).storage, FullStorage)
    assert isinstance(Recorder(2, 5, keep="mean").storage, MeanStorage)
    with pytest.raises(ConfigError, match="metrics.keep must be one of"):
        Recorder(2, 5, keep="some")


def steps(rec, n=12, runs=3, t0=0):
    g = torch.Generator().manual_seed(1)
    for t in range(t0, t0 + n):
        rec.record_shared(t, {"optimal_action": t // 5, "optimal_param": float(t // 5)})
        rec.record(t, {"reward": torch.randn(runs, generator=g), "theta": torch.randn(runs, 2, generator=g),
                       "action": torch.randint(0, 3, (runs,), generator=g)})


def test_mean_storage_keeps_means_quantiles_and_segment_sums_of_the_full_arrays():
    # chunks of 4 against segments of 5: the second and third chunks are split at a segment's start
    full, mean = Recorder(3, 12, chunk=4), Recorder(3, 12, keep="mean", chunk=4, quantiles_of=["reward"])
    steps(full)
    steps(mean)
    a, m = full.arrays(), mean.arrays()
    assert m["reward"].shape == (1, 12) and m["theta"].shape == (1, 12, 2) and m["reward_q50"].shape == (1, 12)
    assert np.allclose(m["reward"][0], a["reward"].mean(0)) and np.allclose(m["theta"][0], a["theta"].mean(0))
    assert np.allclose(m["reward_q50"][0], np.quantile(a["reward"], 0.5, axis=0))
    assert m["segment_start"].tolist() == [0, 5, 10]
    sums = m["reward_segment_sum"].reshape(3, 3)
    want = np.stack([a["reward"][:, s:e].sum(1) for s, e in ((0, 5), (5, 10), (10, 12))])
    assert np.allclose(sums, want) and m["reward_segment_count"].tolist() == [5] * 6 + [2] * 3


@pytest.mark.parametrize("keep", ["all", "mean"])
def test_state_and_arrays_of_the_first_steps_refill_a_recorder_that_continues_identically(keep):
    whole, part = Recorder(3, 20, keep=keep, chunk=4), Recorder(3, 20, keep=keep, chunk=4)
    steps(whole, 20)
    steps(part, 7)
    state, arrays = part.state(), part.arrays_torch(7)
    resumed = Recorder(3, 20, keep=keep, chunk=4)
    resumed.load({name: arrays[name] for name in state["names"]}, state["shared"], state=state)
    g = torch.Generator().manual_seed(1)
    for _ in range(7):  # the same random stream as `steps`
        torch.randn(3, generator=g), torch.randn(3, 2, generator=g), torch.randint(0, 3, (3,), generator=g)
    for t in range(7, 20):
        resumed.record_shared(t, {"optimal_action": t // 5, "optimal_param": float(t // 5)})
        resumed.record(t, {"reward": torch.randn(3, generator=g), "theta": torch.randn(3, 2, generator=g),
                           "action": torch.randint(0, 3, (3,), generator=g)})
    a, b = whole.arrays(), resumed.arrays()
    assert list(a) == list(b)
    for name in a:
        assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name], equal_nan=True), name


def test_quantiles_of_a_quantity_the_run_does_not_record_are_refused_at_the_first_step():
    rec = Recorder(3, 5, keep="mean", quantiles_of=["reward", "nonsense", "theta"])
    with pytest.raises(ConfigError, match=r"metrics.quantiles_of: \['nonsense', 'theta'\] are not among the per-run "
                                          r"float scalars of this run: \['reward'\]"):
        steps(rec, 1)


def test_the_default_quantiles_of_skip_the_quantities_of_other_tasks():
    rec = Recorder(3, 5, keep="mean", quantiles_of=list(recorder_module.QUANTILES_OF))  # no episode_return here
    steps(rec, 5)
    assert {"reward_q10", "reward_q50", "reward_q90"} <= set(rec.arrays()) and "episode_return_q50" not in rec.arrays()


def test_save_npz_writes_uncompressed_arrays_that_numpy_alone_reads_back(tmp_path):
    arrays = {"x": np.arange(12.0).reshape(3, 4).T, "s": np.arange(4)}  # a transposed view, as the recorder gives
    save_npz(tmp_path / "metrics.npz", arrays)
    with np.load(tmp_path / "metrics.npz") as npz:
        assert np.array_equal(npz["x"], arrays["x"]) and np.array_equal(npz["s"], arrays["s"])
    save_npz(tmp_path / "small.npz", arrays, compress=True)
    with np.load(tmp_path / "small.npz") as npz:
        assert np.array_equal(npz["x"], arrays["x"])
    with zipfile.ZipFile(tmp_path / "metrics.npz") as plain, zipfile.ZipFile(tmp_path / "small.npz") as small:
        assert {i.compress_type for i in plain.infolist()} == {zipfile.ZIP_STORED}
        assert {i.compress_type for i in small.infolist()} == {zipfile.ZIP_DEFLATED}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.npz", "small.npz"]  # no temporary file left


def test_save_npz_on_a_full_disk_names_the_file_and_leaves_no_partial_file(tmp_path, monkeypatch):
    path = tmp_path / "metrics.npz"
    save_npz(path, {"x": np.zeros(3)})

    def disk_full(f, arrays, compress):
        f.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(recorder_module, "_write_npz", disk_full)
    with pytest.raises(OutputError, match=f"cannot write {path}: No space left on device"):
        save_npz(path, {"x": np.ones(3)})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.npz"]
    monkeypatch.undo()
    assert np.load(path)["x"].tolist() == [0.0, 0.0, 0.0]  # the previous file is kept
