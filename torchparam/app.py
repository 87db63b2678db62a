"""The application: build an experiment from a config, run it with its sinks, keep everything it produced."""

from __future__ import annotations

import contextlib
import copy
import json
import signal
import subprocess
import sys
import threading
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import get_class
from omegaconf import DictConfig, OmegaConf, open_dict

from torchparam import sweep
from torchparam.allocator import keep_freed_memory
from torchparam.checkpoint import CHECKPOINT, load_checkpoint, restore, resume_config
from torchparam.config import build, check_run_config, to_container
from torchparam.errors import CheckpointError, ConfigError, OutputError
from torchparam.evaluate import GreedyEvaluation, is_saved_key, policy_state_of
from torchparam.experiment import CompiledStepper, EagerStepper, Experiment, Sink, stat_name
from torchparam.guard import FiniteGuard
from torchparam.hparams import run_hparams
from torchparam.recorder import Recorder
from torchparam.sinks import METRICS, Artifacts, Checkpointer, Progress, TensorBoard

ERROR = "error.txt"
SPOOL = ".metrics.spool"


class Interrupted(Exception):
    """The run was stopped by SIGINT or SIGTERM after saving everything; carries what is needed to resume."""

    def __init__(self, out_dir: Path, step: int, steps: int, signum: int, saved: int | None = None):
        super().__init__(f"interrupted by signal {signum} at step {step} of {steps}")
        self.out_dir, self.step, self.steps, self.signum = out_dir, step, steps, signum
        #: the step of the checkpoint on disk (None: none was written); below ``step`` after a second signal
        self.saved = saved

    @property
    def resume_command(self) -> str:
        return f"python -m torchparam.run resume={self.out_dir} steps={self.steps}"

    @property
    def finish_command(self) -> str | None:
        """The command that plays the final evaluation at the checkpoint's step (None: no checkpoint)."""
        return None if self.saved is None else f"python -m torchparam.run resume={self.out_dir} steps={self.saved}"


def build_experiment(cfg: DictConfig, sinks: Sequence[Sink] | None = None, spool_dir: Path | None = None) -> Experiment:
    """Compose environment, agent and explorer from a config (``cfg.runs`` runs on ``cfg.device``).

    Args:
        cfg: the composed run config.
        sinks: what watches the steps (default: the finite guard when ``check_finite``, else nothing).
        spool_dir: where ``metrics.store=disk`` keeps the trajectories while the run goes (default: a
            temporary folder).
    """
    grid = sweep.grid(to_container(cfg.sweep))
    combos = sweep.combinations(grid)
    check_run_config(cfg, combinations=len(combos))
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))  # tiny ops: one thread beats a pool that must wake up
    # Softmax probabilities of confident runs fall below 1.2e-38 (a quarter of them for meta at
    # R=1000) and subnormal arithmetic is slow on x86; flushing changes no action (docs/PERFORMANCE.md)
    torch.set_flush_denormal(bool(cfg.flush_denormal))
    keep_freed_memory()  # deep updates: freed activations stay in the heap (torchparam/allocator.py)
    device = torch.device(cfg.device)
    generator = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
    runs = int(cfg.runs) * len(combos)
    env = build(cfg.env, runs=runs, device=device)
    first = with_first_values(cfg, combos)
    with swept_values_named("agent", combos[0]):
        agent = build(first.agent, runs=runs, obs_dim=env.obs_dim, space=env.space, generator=generator).to(device)
    with swept_values_named("explorer", combos[0]):
        explorer = build(first.explorer, runs=runs, num_actions=env.space.num_actions,
                         num_params=env.space.num_params).to(device)
    if device.type != "cpu":
        generator = torch.Generator(device=device).manual_seed(int(cfg.seed))
    recorder = Recorder(runs, int(cfg.steps), keep=cfg.metrics.keep, quantiles=list(cfg.metrics.quantiles),
                        quantiles_of=list(cfg.metrics.quantiles_of), drop=list(cfg.metrics.drop),
                        store=cfg.metrics.store, spool_dir=spool_dir)
    stepper = CompiledStepper(int(cfg.compile), env) if cfg.compile else EagerStepper()
    if sinks is None:
        sinks = [FiniteGuard()] if cfg.check_finite else []
    exp = Experiment(env, agent, explorer, int(cfg.steps), generator, recorder=recorder, stepper=stepper,
                     sinks=sinks)
    exp.per_run = sweep.apply({"agent": agent, "explorer": explorer}, combos, int(cfg.runs)) if grid else {}
    check_episodes(cfg, exp)
    return exp


def check_episodes(cfg: DictConfig, exp: Experiment) -> None:
    """Refuse settings that count episodes (swept values included) on a task that never ends one: they would
    stay where they start, and a greedy evaluation would play ``evaluate.max_steps`` steps for a NaN."""
    if getattr(exp.env, "episodic", True):
        return
    task = type(exp.env).__name__
    waiting = [*exp.explorer.episode_settings(), *getattr(exp.agent, "episode_settings", list)()]
    if waiting:
        setting, consequence = waiting[0]
        raise ConfigError(f"{setting}: {task} never ends an episode (each run is one endless episode), so "
                          f"{consequence}")
    ev = cfg.evaluate
    asked = next((f"evaluate.{key}={str(ev[key]).lower()}" for key in ("every", "final_episodes", "keep_best")
                  if ev[key]), None)
    if asked is not None:
        raise ConfigError(f"{asked}: {task} never ends an episode, so there is no greedy return to evaluate; "
                          f"set evaluate.every=0 and evaluate.final_episodes=0")


def load_run(run_dir: Path | str, device: str = "cpu") -> tuple[DictConfig, Experiment]:
    """The config and the experiment of a finished or interrupted run, restored to its checkpoint.

    For diagnoses of a trained agent (``examples/actor_gap.py``, ``examples/goal_outcomes.py``): the
    experiment is built from the checkpoint's own config, on ``device`` wherever the run trained.

    Raises:
        CheckpointError: naming the file, when the checkpoint or its ``metrics.npz`` is missing or unreadable.
    """
    run_dir = Path(run_dir)
    state = load_checkpoint(run_dir / CHECKPOINT)
    cfg = OmegaConf.create(state["config"])
    cfg.device = device
    exp = build_experiment(cfg)
    restore(exp, state, run_dir / METRICS)
    return cfg, exp


def with_first_values(cfg: DictConfig, combos: list[dict[str, Any]]) -> DictConfig:
    """A copy of ``cfg`` whose swept hyper-parameters hold the grid's first values, to build the modules
    with (see :func:`torchparam.sweep.first_values`); ``cfg`` itself when nothing is swept."""
    if not combos[0]:
        return cfg
    out = copy.deepcopy(cfg)
    with open_dict(out):
        for group in ("agent", "explorer"):
            for name, value in sweep.first_values(group, get_class(out[group]._target_), combos).items():
                out[group][name] = value
    return out


@contextlib.contextmanager
def swept_values_named(group: str, first_combo: dict[str, Any]) -> Iterator[None]:
    """A module built with the grid's first values and refused by its own checks names the sweep.

    Every value alone was checked by :func:`torchparam.sweep.first_values`; the constructor checks the
    relations between them (meta's ``sigma_zero`` within ``sigma_max``), and its error speaks of the
    module's key: this says the value came from the grid, and which values the module was built with.
    """
    swept = {key: value for key, value in first_combo.items() if key.partition(".")[0] == group}
    try:
        yield
    except ConfigError as error:
        if not swept:
            raise
        given = ", ".join(f"sweep.{key} = {value!r}" for key, value in swept.items())
        raise ConfigError(f"sweep: {error} (built with the grid's first values: {given})") from None


def code_version(where: Path | None = None) -> dict[str, Any]:
    """The ``code`` entry of ``summary.json``: the package version and, in a git checkout, its commit.

    A refactor that only reorders floating-point sums changes every later bit of a deep run, so a result
    can be repeated exactly only at the commit that made it. ``commit`` and ``dirty`` (tracked files
    changed since it) are null where the package's own files are not tracked by a git work tree (an
    installed copy, even one inside a checkout's ignored virtual environment) or git cannot be run.
    """
    from torchparam import __version__

    where = Path(__file__).resolve().parent if where is None else Path(where)

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    tracked = git("ls-files", "--error-unmatch", ".") is not None  # some file here is in the work tree's index
    commit = git("rev-parse", "--verify", "HEAD") if tracked else None
    status = git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {"version": __version__, "commit": commit, "dirty": None if status is None else bool(status)}


def describe(cfg: DictConfig) -> dict[str, Any]:
    """The ``config`` entry of ``summary.json``: seed, runs, steps, device and the three groups."""
    container = to_container(cfg)
    return {k: container[k] for k in ("seed", "runs", "steps", "device", "env", "agent", "explorer")}


def run_experiment(cfg: DictConfig, out_dir: Path, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Run a configured experiment (or resume one) and write its artifacts into ``out_dir``.

    Whatever happens inside the loop, everything recorded up to the last step is written
    (``summary.json``, ``metrics.npz``, a checkpoint, TensorBoard, the figure) before the error
    propagates; a failure also writes ``error.txt`` first. A resume that is refused (a missing or
    untrusted checkpoint, changed keys, too few steps) writes nothing into the run it names.
    SIGINT and SIGTERM take effect at the next step boundary: everything is saved and
    :class:`Interrupted` is raised; a second signal stops at once, keeping the previous checkpoint.

    Args:
        cfg: the composed config.
        out_dir: the run directory (for a resume, the resumed run's directory).
        overrides: the command line's overrides (a resume refuses those that would change the run).

    Returns:
        The summary (also written to ``summary.json``).
    """
    out_dir = Path(out_dir)
    resuming = bool(cfg.resume)
    try:
        state = None
        if resuming:
            run_dir = resume_dir(cfg.resume)
            state = load_checkpoint(run_dir / CHECKPOINT)
            cfg = resume_config(cfg, state, list(overrides), ended=ended_as(run_dir, int(state["t"])))
        exp = build_experiment(cfg, spool_dir=out_dir / SPOOL)
        if state is not None:
            try:
                restore(exp, state, run_dir / METRICS)
            except BaseException:
                exp.recorder.close()  # a refused resume leaves no spool behind
                raise
    except BaseException as error:
        if not resuming:
            write_failure(out_dir, error)
        raise
    out_dir.mkdir(parents=True, exist_ok=True)
    if resuming:
        record_resume(out_dir, cfg, overrides)
    config_yaml = OmegaConf.to_yaml(cfg, resolve=True)
    dashboard = make_dashboard(exp, out_dir, points=int(cfg.dashboard.points),
                               config_yaml=config_yaml if state is None else None, written=exp.t)
    evaluation = make_evaluation(cfg, exp, run_dir / METRICS if state is not None else None)
    artifacts = Artifacts(out_dir, describe(cfg), int(cfg.runs), compress=bool(cfg.metrics.compress),
                          evaluation=evaluation, code=code_version())
    every = int(cfg.checkpoint_every) if cfg.checkpoint and cfg.checkpoint_every else int(cfg.flush_every)
    checkpointer = Checkpointer(out_dir, artifacts, config_yaml, lambda: exp.t,
                                every=int(cfg.checkpoint_every) if cfg.checkpoint else 0, at_end=bool(cfg.checkpoint))
    if state is not None:
        checkpointer.saved_at = int(state["t"])
    explorer_name = cfg.explorer._target_.rsplit(".", 1)[-1]
    exp.sinks += [*([evaluation] if evaluation is not None else []),
                  Progress(bool(cfg.progress), tty=sys.stderr.isatty()), artifacts, checkpointer,
                  TensorBoard(dashboard, every, artifacts, run_hparams(to_container(cfg)), figure=bool(cfg.figure),
                              title=f"{explorer_name}, {exp.env.runs} runs")]
    failure: BaseException | None = None
    status = "ok"
    with StopOnSignal() as stop, QuietWriterThreads():
        try:
            while exp.t < exp.steps and stop.received is None:
                exp.step()
            if stop.received is not None:
                status = "interrupted"
        except KeyboardInterrupt as error:  # a second signal, or Ctrl-C outside our handler: mid-step
            failure, status = error, "interrupted"
            checkpointer.skip_end = True
        except BaseException as error:
            failure, status = error, "failed"
            write_failure(out_dir, error)
        try:
            errors = exp.end(status)
        finally:
            exp.recorder.close()  # the spool of metrics.store=disk: metrics.npz holds it all now
    if failure is not None and not isinstance(failure, KeyboardInterrupt):
        raise failure
    if errors:
        write_failure(out_dir, errors[0])
        raise errors[0]
    if status == "interrupted":
        raise Interrupted(out_dir, exp.t, exp.steps, stop.received or signal.SIGINT, saved=checkpointer.saved_at)
    return artifacts.summary


def make_evaluation(cfg: DictConfig, exp: Experiment, metrics: Path | None) -> GreedyEvaluation | None:
    """The greedy evaluation of ``cfg.evaluate`` (None when it asks for none), continuing a resumed curve."""
    ev = cfg.evaluate
    if not (ev.every or ev.final_episodes or ev.keep_best):  # keep_best without a curve is refused below
        return None
    runs, device = exp.env.runs, torch.device(cfg.device)
    evaluation = GreedyEvaluation(lambda: build(cfg.env, runs=runs, device=device), int(cfg.seed), every=ev.every,
                                  episodes=ev.episodes, final_episodes=ev.final_episodes,
                                  success_return=ev.success_return, max_steps=ev.max_steps,
                                  keep_best=ev.keep_best)
    if evaluation.keep_best:
        policy_state_of(exp.agent)  # an agent without weights to keep fails now, not at the first curve point
    if metrics is not None and metrics.is_file():
        with np.load(metrics) as saved:
            if "eval_step" in saved:
                evaluation.load({k: saved[k] for k in saved.files if is_saved_key(k)}, exp.t, runs=runs)
    return evaluation


def make_dashboard(exp: Experiment, out_dir: Path, points: int, config_yaml: str | None, written: int) -> Any:
    """The TensorBoard writer of a run; ``config_yaml`` (given at the run's first start only) goes in as text."""
    from torchparam.dashboard import Dashboard

    tags = {stat_name(tag): tag for tag in exp.explorer.stats()}
    try:
        dashboard = Dashboard(out_dir / "tb", exp.env.space.num_actions, steps=exp.steps, points=points, tags=tags)
        if config_yaml is not None:
            dashboard.add_config(config_yaml)
    except OSError as error:
        raise OutputError(f"could not write TensorBoard files under {out_dir / 'tb'}: {error.strerror or error}") \
            from error
    dashboard.written = written
    return dashboard


def ended_as(run_dir: Path, step: int) -> str | None:
    """How the run in ``run_dir`` ended at ``step``, by its ``summary.json``: ``"ok"``, ``"failed"``, ...

    None when the summary is unreadable or describes another step (a process killed after a later one).
    """
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
        return summary["status"] if summary.get("steps_done") == step else None
    except (OSError, ValueError, AttributeError, KeyError, TypeError):
        return None


def resume_dir(resume: str) -> Path:
    """The run directory named by ``resume=``, checked: it exists, is a folder and holds a checkpoint."""
    path = Path(resume)
    if not path.exists():
        raise CheckpointError(f"resume={resume}: no such run directory")
    if not path.is_dir():
        raise CheckpointError(f"resume={resume}: expected a run directory (holding {CHECKPOINT}), got a file")
    return path


def record_resume(out_dir: Path, cfg: DictConfig, overrides: Sequence[str]) -> None:
    """Keep the accepted resume's overrides and config beside Hydra's record of the first call."""
    folder = out_dir / ".hydra-resume"
    folder.mkdir(exist_ok=True)
    OmegaConf.save(OmegaConf.create(list(overrides)), folder / "overrides.yaml")
    OmegaConf.save(cfg, folder / "config.yaml")


def write_failure(out_dir: Path, error: BaseException) -> None:
    """``error.txt``: the exception's type and message on the first line, then the traceback (best effort)."""
    lines = traceback.format_exception(type(error), error, error.__traceback__)
    try:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        (Path(out_dir) / ERROR).write_text(f"{type(error).__name__}: {error}\n\n" + "".join(lines))
    except OSError:  # a full disk: the error still reaches the caller and the console
        pass


class QuietWriterThreads:
    """A background writer (TensorBoard's) that fails with an OSError prints no traceback of its own.

    Its writer raises the same error again at the next write from the loop, where the sink turns
    it into one :class:`~torchparam.errors.OutputError` line; other thread errors print as usual.
    """

    def __enter__(self) -> QuietWriterThreads:
        self.previous = threading.excepthook

        def hook(args: threading.ExceptHookArgs) -> None:
            if not (args.exc_type is not None and issubclass(args.exc_type, OSError)):
                self.previous(args)

        threading.excepthook = hook
        return self

    def __exit__(self, *exc):
        threading.excepthook = self.previous
        return False


class StopOnSignal:
    """SIGINT and SIGTERM set :attr:`received`; the loop stops at the next step boundary.

    A signal never interrupts a step halfway, so the state saved after it is the state between two
    steps and a resume continues bit for bit. A second signal raises ``KeyboardInterrupt`` at once
    (for a step that hangs); the previous checkpoint is then kept.
    """

    def __init__(self) -> None:
        self.received: int | None = None
        self.previous: dict[int, Any] | None = None

    def _handle(self, signum, frame):
        if self.received is not None:
            raise KeyboardInterrupt
        self.received = signum

    def __enter__(self):
        try:
            self.previous = {s: signal.signal(s, self._handle) for s in (signal.SIGTERM, signal.SIGINT)}
        except ValueError:  # not the main thread: leave the signals alone
            self.previous = None
        return self

    def __exit__(self, *exc):
        if self.previous:
            for s, handler in self.previous.items():
                signal.signal(s, handler)
        return False
