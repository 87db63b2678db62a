"""The disk storage (store="disk" | "auto"): the same arrays as in memory, streamed to metrics.npz and back."""

import warnings

import numpy as np
import pytest
import torch
from test_checkpoint import advance, assert_same, build

from torchparam import checkpoint
from torchparam import recorder as recorder_module
from torchparam.errors import ConfigError
from torchparam.recorder import DiskStorage, FullStorage, MeanStorage, Recorder, save_npz

R = 4


def record(rec, steps=13, t0=0, chunked=False):
    """Float scalars with NaN, [R, K] and [R, K, P] floats, integers and booleans, and shared values."""
    g = torch.Generator().manual_seed(t0)
    values = []
    for t in range(t0, t0 + steps):
        episode_return = torch.randn(R, generator=g)
        episode_return[t % R] = float("nan")
        values.append({"reward": torch.randn(R, generator=g), "prob": torch.rand(R, 3, generator=g),
                       "w": torch.randn(R, 2, 3, generator=g), "action": torch.randint(0, 3, (R,), generator=g),
                       "done": torch.rand(R, generator=g) > 0.5, "episode_return": episode_return})
    for i, step in enumerate(values):
        rec.record_shared(t0 + i, {"optimal_action": (t0 + i) // 5, "optimal_param": float((t0 + i) // 5)})
        if not chunked:
            rec.record(t0 + i, step)
    if chunked:
        rec.record_chunk(t0, {name: torch.stack([step[name] for step in values]) for name in values[0]})


def assert_equal(a, b):
    assert list(a) == list(b)
    for name in a:
        assert a[name].shape == b[name].shape and a[name].dtype == b[name].dtype, name
        assert np.array_equal(a[name], b[name], equal_nan=True), name


@pytest.mark.parametrize("chunked", [False, True])
def test_disk_storage_gives_the_arrays_of_the_memory_storage(tmp_path, chunked):
    memory, disk = Recorder(R, 20, chunk=3), Recorder(R, 20, chunk=3, store="disk", spool_dir=tmp_path / "spool")
    assert isinstance(disk.storage, DiskStorage) and isinstance(memory.storage, FullStorage)
    for rec in (memory, disk):
        record(rec, chunked=chunked)
    for upto in (0, 1, 7, 13):
        views = disk.arrays(upto, copy=False)
        assert_equal(memory.arrays(upto), views)
        assert_equal(memory.arrays(upto, copy=False), disk.arrays(upto))
        assert not views["w"].flags.writeable and views["w"].shape == (R, upto, 2, 3)
        assert isinstance(views["w"], np.memmap) or upto == 0  # numpy gives empty slices as plain arrays
    assert_equal(memory.arrays_torch(13), disk.arrays_torch(13))
    assert_equal(memory.arrays(), disk.arrays())  # steps never written: NaN for floats, 0 otherwise
    assert torch.isnan(disk.buffers["reward"][:, 13:]).all()
    assert memory.state() == disk.state()


def test_a_quantity_first_recorded_later_reads_nan_before_in_both_storages(tmp_path):
    memory, disk = Recorder(R, 12, chunk=4), Recorder(R, 12, chunk=4, store="disk", spool_dir=tmp_path)
    for rec in (memory, disk):
        for t in range(10):
            rec.record(t, {"reward": torch.full((R,), float(t)), **({"late": torch.ones(R, 2)} if t >= 6 else {})})
    assert_equal(memory.arrays(10), disk.arrays(10))
    assert np.isnan(disk.arrays(10)["late"][:, :6]).all()


def test_keep_mean_ignores_the_store_and_the_store_is_checked():
    assert isinstance(Recorder(2, 5, keep="mean", store="disk").storage, MeanStorage)
    with pytest.raises(ConfigError, match="metrics.store must be one of"):
        Recorder(2, 5, store="ssd")


def test_auto_spools_to_disk_only_when_the_full_buffers_exceed_the_threshold(tmp_path, monkeypatch):
    small = Recorder(R, 20, store="auto", spool_dir=tmp_path / "a")
    record(small, 3)
    small.flush()  # the choice is made at the first write
    assert isinstance(small.storage, FullStorage)
    monkeypatch.setattr(recorder_module, "AUTO_DISK_BYTES", 20 * R * 50)  # the buffers hold 20 * R * 53 bytes
    large, memory = Recorder(R, 20, store="auto", spool_dir=tmp_path / "b"), Recorder(R, 20)
    record(large, 13)
    record(memory, 13)
    large.flush()
    assert isinstance(large.storage, DiskStorage) and (tmp_path / "b").is_dir()
    assert_equal(memory.arrays(13), large.arrays(13))


def test_metrics_npz_from_disk_equals_the_one_from_memory_and_the_spool_is_removed(tmp_path):
    spool = tmp_path / "run" / ".metrics.spool"
    memory, disk = Recorder(R, 20, chunk=3), Recorder(R, 20, chunk=3, store="disk", spool_dir=spool)
    for rec in (memory, disk):
        record(rec)
    killed = tmp_path / "killed" / ".metrics.spool"  # the spool of a run that was killed, resumed in the same folder
    killed.mkdir(parents=True)
    (killed / "7_stale.raw").write_bytes(b"left by a killed run")
    other = Recorder(R, 20, store="disk", spool_dir=killed)
    record(other, 2)
    other.flush()
    assert (killed / "0_reward.raw").is_file() and not (killed / "7_stale.raw").exists()
    other.close()
    assert not killed.exists()
    per_run = {"sweep_sigma": np.arange(R, dtype=np.float32)}
    for compress in (False, True):
        save_npz(tmp_path / "memory.npz", {**memory.arrays(13, copy=False), **per_run}, compress=compress)
        save_npz(tmp_path / "disk.npz", {**disk.arrays(13, copy=False), **per_run}, compress=compress)
        with np.load(tmp_path / "memory.npz") as a, np.load(tmp_path / "disk.npz") as b:
            assert_equal({k: a[k] for k in a.files}, {k: b[k] for k in b.files})
            assert b["w"].flags.f_contiguous and b["w"].shape == (R, 13, 2, 3)  # the files' order: no transposition
    assert sorted(p.name for p in spool.iterdir()) == sorted(f"{i}_{name}.raw" for i, name in enumerate(
        ["reward", "prob", "w", "action", "done", "episode_return"]))
    means = disk.means(13)
    disk.close()
    assert not spool.exists() and (tmp_path / "run").is_dir()  # the folder goes with its files
    with pytest.raises(RuntimeError, match="was closed"):
        disk.arrays(13)
    assert_equal(means, disk.means(13))  # the means stay
    disk.close()  # twice is fine
    temporary = Recorder(R, 5, store="disk")  # no spool_dir: a temporary folder, removed as well
    record(temporary, 2)
    folder = temporary.storage.dir
    assert folder.is_dir()
    temporary.close()
    assert not folder.exists()


def test_save_npz_copies_the_disk_views_from_their_files_not_through_memory(tmp_path, monkeypatch):
    disk = Recorder(R, 20, chunk=3, store="disk", spool_dir=tmp_path / "spool")
    record(disk)
    views = disk.arrays(13, copy=False)
    extents = recorder_module._file_extents(views["w"])
    assert extents is not None and len(extents[1]) == 6 and all(size == 13 * R * 4 for _, size in extents[1])
    written = []
    monkeypatch.setattr(np.lib.format, "write_array", lambda f, a, **kw: written.append(a.shape))
    save_npz(tmp_path / "disk.npz", views)
    assert written == [(13,), (13,)]  # only the shared arrays, which live in memory


def test_means_are_the_nan_means_over_runs_of_the_full_arrays(tmp_path):
    memory, disk = Recorder(R, 20, chunk=3), Recorder(R, 20, chunk=3, store="disk", spool_dir=tmp_path)
    mean = Recorder(R, 20, chunk=3, keep="mean")
    for rec in (memory, disk, mean):
        record(rec)
    full, means = memory.arrays(13), memory.means(13)
    assert_equal(means, disk.means(13))
    assert sorted(means) == sorted(full)
    for name, value in full.items():
        if name.startswith("optimal"):
            assert np.array_equal(means[name], value)
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            expected = np.nanmean(value.astype(np.float32), axis=0)[None]
        assert means[name].dtype == np.float32 and means[name].shape == (1, 13, *value.shape[2:]), name
        np.testing.assert_allclose(means[name], expected, rtol=1e-6, atol=1e-7, err_msg=name)
    assert np.isnan(memory.means()["reward"][:, 13:]).all()
    own = {k: v for k, v in mean.arrays(13).items() if "segment" not in k}  # keep="mean": its own arrays (quantiles
    assert_equal(mean.means(13), own)  # included), without the per-run segment sums
    assert "reward_q50" in mean.means(13)


@pytest.mark.parametrize("saved_store, resumed_store, compress", [
    ("disk", "disk", False), ("memory", "disk", False), ("disk", "memory", False), ("memory", "auto", True)])
def test_the_first_steps_reloaded_into_either_storage_continue_identically(tmp_path, monkeypatch, saved_store,
                                                                           resumed_store, compress):
    part = Recorder(R, 20, chunk=4, store=saved_store, spool_dir=tmp_path / "a")
    record(part, 7)
    save_npz(tmp_path / "metrics.npz", part.arrays(7, copy=False), compress=compress)
    state = part.state()
    part.close()
    steps = checkpoint.read_steps(tmp_path / "metrics.npz", 7, state["names"], set(state["shared"]))
    assert isinstance(steps["w"], np.memmap) != compress and steps.header("w") == ((R, 7, 2, 3), np.dtype(np.float32))
    monkeypatch.setattr(recorder_module, "AUTO_DISK_BYTES", 0)  # auto: chosen from the saved shapes
    resumed = Recorder(R, 20, chunk=4, store=resumed_store, spool_dir=tmp_path / "b")
    resumed.load(steps, state["shared"], state=state)
    assert isinstance(resumed.storage, FullStorage if resumed_store == "memory" else DiskStorage)
    record(resumed, 13, t0=7)
    again = Recorder(R, 20, chunk=4)  # the same steps without the reload (the random stream starts over at t0)
    record(again, 7)
    record(again, 13, t0=7)
    assert_equal(again.arrays(), resumed.arrays())
    assert_equal(again.means(), resumed.means())


def disk_experiment(steps, spool, *overrides):
    """An app-built experiment whose recorder spools to disk (the app's own recorder, with store= and spool_dir=)."""
    exp = build(steps, *overrides)
    r = exp.recorder
    exp.recorder = Recorder(r.runs, r.steps, keep=r.keep, quantiles=r.quantiles, quantiles_of=list(r.quantiles_of),
                            drop=list(r.drop), store="disk", spool_dir=spool)
    return exp


@pytest.mark.parametrize("explorer", ["fixed", "kalman"])
def test_a_disk_stored_run_resumes_from_its_checkpoint_bit_for_bit(tmp_path, explorer):
    whole = advance(build(90, f"explorer={explorer}"), 90)
    part = advance(disk_experiment(45, tmp_path / "part.spool", f"explorer={explorer}"), 45)
    save_npz(tmp_path / "metrics.npz", {**part.recorder.arrays(part.t, copy=False), **part.per_run})
    checkpoint.save_checkpoint(tmp_path / "checkpoint.pt", part, "steps: 1", part.t)
    part.recorder.close()
    assert not (tmp_path / "part.spool").exists()
    resumed = disk_experiment(90, tmp_path / "resumed.spool", f"explorer={explorer}")
    checkpoint.restore(resumed, checkpoint.load_checkpoint(tmp_path / "checkpoint.pt"), tmp_path / "metrics.npz")
    assert resumed.t == 45 and isinstance(resumed.recorder.storage, DiskStorage)
    assert_same(whole, advance(resumed, 90))
    assert_equal(whole.recorder.means(90), resumed.recorder.means(90))
