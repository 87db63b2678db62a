"""Atomic save and exact resume of an experiment: its state in ``checkpoint.pt``, its steps in ``metrics.npz``."""

from __future__ import annotations

import math
import pickle
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from torchparam.atomic import write_atomically
from torchparam.errors import CheckpointError, ConfigError

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.npz"
#: the layout this module writes and reads: 2 holds no trajectories (they are read back from metrics.npz)
FORMAT = 2
#: what every checkpoint of :data:`FORMAT` holds
KEYS = ("format", "t", "config", "tb_written", "agent", "explorer", "env", "obs", "generator", "recorder")
#: config keys a resume may change (a key or a group of them): they steer the process and its outputs, not the
#: numbers of the runs; the rest comes from the checkpointed config
RESUMABLE_KEYS = ("steps", "progress", "flush_every", "figure", "checkpoint", "checkpoint_every", "resume",
                  "dashboard", "metrics.compress", "metrics.store")


def save_checkpoint(path: Path, exp: Any, config_yaml: str, tb_written: int) -> None:
    """Write everything needed to continue ``exp`` bit for bit, except the trajectories, atomically.

    The recorded steps are not in the checkpoint: :func:`restore` reads them from the ``metrics.npz``
    beside it, so the caller writes ``metrics.npz`` (holding at least ``exp.t`` steps) *before* each
    checkpoint. The file is written to a temporary name, synced, and moved over the old one with
    ``os.replace``, so a kill during the write leaves the previous checkpoint loadable. Every value
    is a tensor, a plain container, a string or a number, so it loads with ``weights_only=True``.

    Args:
        path: the checkpoint file.
        exp: an experiment (``agent``, ``explorer``, ``env``, ``obs``, ``generator``, ``t``, ``recorder``).
        config_yaml: the composed config, so ``resume=RUN_DIR`` can rebuild the same experiment.
        tb_written: the first step not yet written to TensorBoard.

    Raises:
        OutputError: naming the file, when it cannot be written; no temporary file is left behind.
    """
    path = Path(path)
    state = {
        "format": FORMAT,
        "t": int(exp.t),
        "config": config_yaml,
        "tb_written": int(tb_written),
        "agent": exp.agent.state_dict(),
        "explorer": exp.explorer.state_dict(),
        "env": exp.env.state_dict(),
        "obs": exp.obs,
        "generator": exp.generator.get_state(),
        "recorder": exp.recorder.state(),
    }
    write_atomically(path, lambda f: torch.save(state, f))


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`, without running any code it may hold.

    Returns:
        The saved state, with ``"path"`` (the file read) added, so that :func:`restore` finds the
        ``metrics.npz`` beside it.

    Raises:
        CheckpointError: naming the file, when it is missing, a folder, empty, truncated or corrupt,
            holds anything but tensors and plain values, or is of another format.
    """
    path = Path(path)
    _check_file(path, "checkpoint", "resume: ")
    if path.stat().st_size == 0:
        raise CheckpointError(f"resume: the checkpoint {path} is empty (its write never finished); "
                              "start a new run, or resume from a copy")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        if "GLOBAL" in str(error):  # weights_only refuses any class or function, and runs none
            raise CheckpointError(f"resume: refused to load {path}: it holds objects other than tensors and plain "
                                  f"values, which a torchparam checkpoint never does ({_reason(error)})") from error
        raise CheckpointError(f"resume: {path} is not a readable checkpoint (truncated or corrupt): "
                              f"{_reason(error)}") from error
    except (RuntimeError, EOFError, ValueError, OSError, zipfile.BadZipFile) as error:
        raise CheckpointError(f"resume: {path} is not a readable checkpoint (truncated or corrupt): "
                              f"{_first_line(error)}") from error
    if not isinstance(state, dict):
        raise CheckpointError(f"resume: {path} holds a {type(state).__name__}, expected a checkpoint (a dict)")
    if state.get("format") != FORMAT:
        raise CheckpointError(f"resume: {path} is a checkpoint of format {state.get('format')!r}, this torchparam "
                              f"reads format {FORMAT} (format 1 held the trajectories); start a new run")
    missing = [key for key in KEYS if key not in state]
    if missing:
        raise CheckpointError(f"resume: {path} lacks the keys {missing} of a format {FORMAT} checkpoint")
    return {**state, "path": str(path)}


def restore(exp: Any, state: dict[str, Any], metrics_path: Path | None = None) -> None:
    """Put a freshly built experiment into the checkpointed state (its capacity may be larger).

    The recorder is refilled from the first ``state["t"]`` steps of ``metrics_path`` (a file holding
    more steps, written after the checkpoint, is fine), with the small state the checkpoint holds
    (``keep="mean"``: its segments and per-run sums). The arrays are read one at a time (an
    uncompressed ``metrics.npz`` through ``np.memmap``), so a recorder that spools to disk
    (``store="disk"``) resumes with memory of a block, whichever storage wrote the file.

    Args:
        exp: the experiment, built from the checkpointed config.
        state: from :func:`load_checkpoint`.
        metrics_path: the ``metrics.npz`` to read (default: the one beside the checkpoint).

    Raises:
        CheckpointError: naming the file, when ``metrics.npz`` is missing, unreadable, or holds fewer
            steps or other arrays than the checkpoint needs.
    """
    t = int(state["t"])
    saved = state["recorder"]
    if saved["keep"] != exp.recorder.keep:
        raise CheckpointError(f"resume: the checkpoint recorded with metrics.keep={saved['keep']}, the experiment "
                              f"to restore keeps {exp.recorder.keep!r}")
    if metrics_path is None:
        metrics_path = Path(state["path"]).with_name(METRICS)
    arrays = read_steps(metrics_path, t, saved["names"], set(saved["shared"])) if t else {}
    exp.agent.load_state_dict(state["agent"])
    exp.explorer.load_state_dict(state["explorer"])
    exp.env.load_state_dict(state["env"])
    exp.obs = state["obs"].to(exp.obs.device)
    exp.generator.set_state(state["generator"])
    exp.recorder.load(arrays, saved["shared"], device=exp.obs.device, state=saved)
    exp.t = t


def read_steps(path: Path, t: int, names: Sequence[str], shared: set[str]) -> Steps:
    """The first ``t`` steps of the named arrays of a ``metrics.npz``, read when asked (see :class:`Steps`).

    Per-run arrays are ``[R, T, ...]`` (``[1, T, ...]`` with ``keep="mean"``), shared ones ``[T, ...]``.
    Only the headers are read here, so that a bad file is refused before anything is restored.

    Raises:
        CheckpointError: naming the file, when it is missing or unreadable, lacks an array, or holds
            fewer than ``t`` steps.
    """
    path = Path(path)
    _check_file(path, "trajectories", f"resume: the checkpoint at step {t} reads its ")
    try:
        with zipfile.ZipFile(path) as archive:
            members = {info.filename[:-len(".npy")]: info for info in archive.infolist()
                       if info.filename.endswith(".npy")}
            missing = sorted(set(names) - set(members))
            if missing:
                raise CheckpointError(f"resume: {path} lacks the arrays {missing} that the checkpoint recorded")
            headers = {name: _member_header(path, archive, members[name]) for name in names}
    except CheckpointError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as error:
        raise CheckpointError(f"resume: {path} is not a readable metrics.npz (truncated or corrupt): "
                              f"{_first_line(error)}") from error
    for name, header in headers.items():
        axis = 0 if name in shared else 1
        if len(header.shape) <= axis or header.shape[axis] < t:
            have = header.shape[axis] if len(header.shape) > axis else 0
            raise CheckpointError(f"resume: {path} holds {have} steps of {name!r}, the checkpoint needs {t} "
                                  f"(was metrics.npz written before the checkpoint?)")
    return Steps(path, t, headers, shared)


class _Header(NamedTuple):
    """An ``.npy`` member: its array's header, and where its data starts in the archive (uncompressed members)."""

    shape: tuple[int, ...]
    fortran: bool
    dtype: np.dtype
    offset: int | None  # None: compressed, read through zipfile


def _member_header(path: Path, archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> _Header:
    with archive.open(info) as member:
        version = np.lib.format.read_magic(member)
        read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
            np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read_header(member)
        skip = member.tell()
    if info.compress_type != zipfile.ZIP_STORED:
        return _Header(shape, fortran, dtype, None)
    with open(path, "rb") as f:  # the local header: 30 bytes, then the name and the extra field
        f.seek(info.header_offset)
        local = f.read(30)
        if len(local) < 30 or local[:4] != b"PK\x03\x04":
            raise ValueError(f"bad local header of {info.filename}")
        offset = info.header_offset + 30 + int.from_bytes(local[26:28], "little") + \
            int.from_bytes(local[28:30], "little") + skip
    if offset + math.prod(shape) * dtype.itemsize > path.stat().st_size:
        raise ValueError(f"{info.filename} is cut short")
    return _Header(shape, fortran, dtype, offset)


class Steps(Mapping[str, np.ndarray]):
    """The first ``t`` steps of a ``metrics.npz``'s arrays, each read only when asked, and never kept.

    An uncompressed member is a read-only ``np.memmap`` of the file (so a recorder that spools to
    disk copies it block by block, never holding it whole); a compressed one is read into memory.
    :meth:`header` gives an array's shape and dtype without reading it.
    """

    def __init__(self, path: Path, t: int, headers: dict[str, _Header], shared: set[str]):
        self.path, self.t, self.headers, self.shared = Path(path), t, headers, set(shared)

    def header(self, name: str) -> tuple[tuple[int, ...], np.dtype]:
        """``(shape, dtype)`` of the first ``t`` steps of ``name``."""
        shape = list(self.headers[name].shape)
        shape[0 if name in self.shared else 1] = self.t
        return tuple(shape), self.headers[name].dtype

    def __getitem__(self, name: str) -> np.ndarray:
        header = self.headers[name]
        try:
            if header.offset is None:
                with np.load(self.path, allow_pickle=False) as npz:
                    array = npz[name]
            elif math.prod(header.shape) == 0:
                array = np.empty(header.shape, dtype=header.dtype)
            else:
                array = np.memmap(self.path, dtype=header.dtype, mode="r", offset=header.offset, shape=header.shape,
                                  order="F" if header.fortran else "C")
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:
            raise CheckpointError(f"resume: {self.path} is not a readable metrics.npz (truncated or corrupt): "
                                  f"{_first_line(error)}") from error
        return array[:self.t] if name in self.shared else array[:, :self.t]

    def __iter__(self) -> Iterator[str]:
        return iter(self.headers)

    def __len__(self) -> int:
        return len(self.headers)


def resume_config(cfg: DictConfig, state: dict[str, Any], overrides: Sequence[str] = (),
                  ended: str | None = None) -> DictConfig:
    """The checkpointed run's config, with the keys a resume may change (:data:`RESUMABLE_KEYS`) taken from ``cfg``.

    ``steps`` equal to the steps done finishes an interrupted run without training: its final greedy
    evaluation and summary, which a stopped run does not play.

    Args:
        cfg: the config of the resuming call.
        state: from :func:`load_checkpoint`.
        overrides: the resuming call's overrides (Hydra's task overrides, ``"key=value"``, ``"+key=value"``,
            ``"~key"``, ``"group=option"``); those under ``hydra.`` are free.
        ended: how the run ended at the checkpoint's step (its ``summary.json``'s ``status``: ``"ok"``,
            ``"failed"``, ``"interrupted"``; None: unknown).

    Raises:
        ConfigError: an override changes a key outside :data:`RESUMABLE_KEYS` (the resume keeps the
            checkpointed config), ``steps`` is below the steps already done, or equals them for a
            run that finished or failed there.
    """
    saved = OmegaConf.create(state["config"])
    changed = [_override_key(o) for o in overrides if not _resumable(_override_key(o))
               and (o.lstrip().startswith("~") or not _same(cfg, saved, _override_key(o)))]  # ~key deletes a key
    if changed:
        raise ConfigError(f"resume: {sorted(set(changed))} cannot change on a resume: it continues the checkpointed "
                          f"run with its own config (see {Path(state.get('path', '.')).parent}/.hydra/config.yaml); "
                          f"to run with other values, start a new run without resume= (in another hydra.run.dir)")
    if cfg.steps < state["t"]:
        raise ConfigError(f"resume: steps must be at least the {state['t']} steps already done (steps={state['t']} "
                          f"finishes an interrupted run: its final evaluation and summary), got steps={cfg.steps}")
    if cfg.steps == state["t"] and ended == "ok":
        raise ConfigError(f"resume: the run already finished at step {state['t']}; steps must exceed it, "
                          f"got steps={cfg.steps}")
    if cfg.steps == state["t"] and ended == "failed":
        raise ConfigError(f"resume: the run failed at step {state['t']} (see error.txt); steps={cfg.steps} would "
                          f"only evaluate its failed state")
    for key in RESUMABLE_KEYS:
        value = OmegaConf.select(cfg, key, default=_ABSENT)
        if value is not _ABSENT:
            OmegaConf.update(saved, key, value, force_add=True)
    return saved


_ABSENT = object()


def _override_key(override: str) -> str:
    """``"+sweep.explorer.sigma=[1]"`` -> ``"sweep.explorer.sigma"``; ``"~metrics.drop"`` -> ``"metrics.drop"``."""
    key = override.split("=", 1)[0].lstrip("~+").strip()
    return key.split("@", 1)[0]  # group@package=option


def _resumable(key: str) -> bool:
    return key == "hydra" or key.startswith("hydra.") or any(key == k or key.startswith(k + ".")
                                                             for k in RESUMABLE_KEYS)


def _same(cfg: DictConfig, saved: DictConfig, key: str) -> bool:
    """Whether ``key`` holds the same value in both configs (an override that repeats the checkpointed value)."""
    try:
        a, b = (OmegaConf.select(c, key, default=_ABSENT) for c in (cfg, saved))
    except Exception:  # an interpolation that does not resolve: count it as a change
        return False
    if a is _ABSENT or b is _ABSENT:  # for example experiment=NAME, which no key records
        return False
    def plain(value):
        return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value

    try:
        return plain(a) == plain(b)
    except Exception:
        return False


def _check_file(path: Path, what: str, prefix: str) -> None:
    """A clear error for a missing file, a folder in its place, or a file where a folder was meant."""
    if path.is_dir():
        raise CheckpointError(f"{prefix}{what} file {path} is a folder, expected a file")
    if path.is_file():
        return
    above = next((p for p in path.parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise CheckpointError(f"{prefix}{what} file {path} cannot exist: {above} is a file, expected the run folder")
    if what == "checkpoint":
        raise CheckpointError(f"{prefix}no checkpoint at {path} (runs write one at the end, on interrupt and "
                              f"every checkpoint_every steps)")
    raise CheckpointError(f"{prefix}{what} from {path}, which is missing (it is written before each checkpoint)")


def _first_line(error: BaseException) -> str:
    return (str(error).strip().splitlines() or [type(error).__name__])[0]


def _reason(error: BaseException) -> str:
    """The line of torch's weights-only message that says what was found (not its advice on trust)."""
    boilerplate = ("Weights only load failed", "Please file an issue", "Check the documentation")
    lines = [line.strip() for line in str(error).splitlines() if line.strip() and not line.startswith(boilerplate)]
    return lines[0] if lines else _first_line(error)
