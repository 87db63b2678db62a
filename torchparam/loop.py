"""The experiment loop: act, step, observe, learn, record; then write the run's artifacts."""

from __future__ import annotations

import copy
import json
import logging
import signal
import sys
import traceback
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchparam import plots, sweep
from torchparam.agent import ParamActorCritic
from torchparam.checkpoint import CHECKPOINT, load_checkpoint, restore, save_checkpoint
from torchparam.config import ConfigError, build, check_run_config, to_container
from torchparam.dashboard import Dashboard
from torchparam.envs.base import TensorEnv
from torchparam.explore.base import ExplorationModule, Transition
from torchparam.functional import Drawn
from torchparam.hparams import run_hparams
from torchparam.recorder import Recorder, per_run_means, run_count, save_npz


class Experiment:
    """R runs of one agent, explorer and environment advancing in lockstep.

    Args:
        env: a batched environment.
        agent: the parameterized actor-critic.
        explorer: the exploration controller.
        steps: T, the number of steps to record.
        generator: the one source of randomness of all R runs.
        recorder: where the trajectories go (default: a :class:`Recorder` keeping every run's values).
        compile: 0 (eager), or a number k of steps that :meth:`step` advances at once, through one
            ``torch.compile``-d call of k unrolled steps (see below).

    With ``check_finite`` (on by default) the run stops at the first NaN or infinite reward, Q-value,
    value, theta or recorded explorer statistic, naming the quantity, the run and the step; the check
    runs once per recorder chunk (every few steps, one host synchronisation), and the steps after the
    faulty one are dropped. The explorer's other per-run float buffers are checked at the same time,
    with the step of the check.

    Compiled steps (``compile=k``) pay where a step is many tiny operations (few runs): the random
    numbers of k steps are drawn first, from the same generator in the same order as k eager steps
    would draw them (:class:`~torchparam.functional.Drawn`), and the k steps then run as one call. The
    task must offer ``optimal(t)`` and ``respond(action, a_star, mu_star)`` (the engagement task
    does); steps that do not fill a whole chunk aligned on multiples of k run eagerly. A compiled run
    is reproducible, but its numbers differ from an eager run's in the last bits (fused arithmetic),
    and the first call compiles for a minute or so.
    """

    def __init__(self, env: TensorEnv, agent: ParamActorCritic, explorer: ExplorationModule, steps: int,
                 generator: torch.Generator, recorder: Recorder | None = None, compile: int = 0):
        self.env, self.agent, self.explorer, self.generator = env, agent, explorer, generator
        self.recorder = Recorder(env.runs, steps) if recorder is None else recorder
        self.steps = steps
        self.obs = env.reset(generator)
        self.t = 0
        self.check_finite = True
        self.per_run: dict[str, np.ndarray] = {}  # [R] arrays saved beside the trajectories (sweep values)
        if compile and not (hasattr(env, "optimal") and hasattr(env, "respond")):
            raise ConfigError(f"compile={compile} needs a task with optimal(t) and respond(action, a_star, mu_star) "
                              f"(the engagement task), got {type(env).__name__}")
        self.compile = int(compile)
        self._compiled = torch.compile(_chunk, dynamic=False) if compile else None
        self._plan: list | None = None

    @torch.no_grad()
    def step(self) -> None:
        """Advance every run by one step (a chunk of ``compile`` steps when compiled) and record it.

        Entry t of the records describes step t.
        """
        if self.t >= self.steps:
            raise RuntimeError(f"Experiment.step: all {self.steps} steps are done (the recorder holds no more); "
                               "build the experiment with more steps, or resume it with a larger `steps`")
        if self._compiled is not None and self.t % self.compile == 0 and self.t + self.compile <= self.steps:
            self._step_compiled()
        else:
            if hasattr(self.env, "optimal"):
                a_star, mu_star = self.env.optimal(self.t)
                self.recorder.record_shared(self.t, {"optimal_action": a_star, "optimal_param": float(mu_star)})
            self.obs, values = transition(self.agent, self.explorer, self.env, self.obs, self.generator)
            self.recorder.record(self.t, values)
            self.t += 1
        if self.check_finite:
            if not self.recorder.watch:
                self.recorder.watch = ("reward", "q", "value", "theta",
                                       *(tag.replace("/", "_") for tag in self.explorer.stats()))
            if self.t % self.recorder.chunk < self.compile or self.t % self.recorder.chunk == 0 \
                    or self.t == self.steps or self.recorder.non_finite:
                self._check_finite()

    def _step_compiled(self) -> None:
        """Steps ``[t, t + compile)`` in one compiled call: draw their random numbers, run them, record them."""
        k, t0, env = self.compile, self.t, self.env
        if self._plan is None:  # which random tensors a step draws: a dry run on copies
            agent, explorer, scratch = copy.deepcopy((self.agent, self.explorer, env))
            plan = Drawn(None)
            transition(agent, explorer, scratch, self.obs, plan, env.optimal(t0))
            self._plan = plan.asked
            for real, dry in zip(self.explorer.modules(), explorer.modules()):  # the values it derived from its
                real.__dict__.setdefault("_derived", {}).update(dry.__dict__.get("_derived", {}))  # buffers
        optimal = [env.optimal(t) for t in range(t0, t0 + k)]
        for t, (a_star, mu_star) in enumerate(optimal, start=t0):
            self.recorder.record_shared(t, {"optimal_action": a_star, "optimal_param": float(mu_star)})
        device = self.obs.device
        a_stars = torch.tensor([a for a, _ in optimal], device=device)
        mu_stars = torch.tensor([float(m) for _, m in optimal], device=device)
        draws = Drawn.ahead(self._plan, k, self.generator)
        self.obs, chunks = self._compiled(self.agent, self.explorer, env, self.obs, draws, a_stars, mu_stars)
        env.t += k  # respond() leaves the task's clock to its caller
        self.recorder.record_chunk(t0, chunks)
        self.t += k

    def _check_finite(self) -> None:
        """Stop at the first non-finite value, naming the tensor, the run and the step (one host sync a chunk)."""
        self.recorder.flush()
        bad = self.recorder.non_finite
        if bad is not None:
            self.t = bad.step + 1  # keep the steps up to and including the faulty one
            raise NonFiniteError(f"non-finite value in {bad.name} of run {bad.run} at step {bad.step}")
        runs = self.env.runs
        state = {f"explorer.{n}": b for n, b in self.explorer.named_buffers()
                 if b.is_floating_point() and b.ndim and b.shape[0] == runs}
        if state:
            ok = torch.stack([torch.isfinite(v.reshape(runs, -1)).all(1) for v in state.values()])
            if not bool(ok.all()):
                which, run = (~ok).nonzero()[0].tolist()
                raise NonFiniteError(f"non-finite value in {list(state)[which]} of run {run} at step {self.t - 1} "
                                     f"(checked every {self.recorder.chunk} steps; its recorded values were finite)")


def transition(agent: ParamActorCritic, explorer: ExplorationModule, env: TensorEnv, obs: torch.Tensor,
               generator: torch.Generator | Drawn, optimal: tuple | None = None) -> tuple[torch.Tensor, dict]:
    """One step of every run: act, step the task, observe, learn; the next observation and what to record.

    Args:
        optimal: ``(a_star, mu_star)`` to :meth:`respond` to instead of calling ``env.step`` (compiled steps).
    """
    decision, theta = agent.act(obs, explorer, generator)
    result = env.step(decision.action, generator) if optimal is None else env.respond(decision.action, *optimal)
    explorer.observe(Transition(obs, decision.action, result.reward, result.next_obs,
                                result.terminated, result.truncated))
    update = agent.update(obs, decision.action, result.reward, result.next_obs, result.terminated, theta=theta,
                          center=decision.center)
    squeeze = (lambda x: x.squeeze(-1)) if env.space.num_params == 1 else (lambda x: x)  # noqa: E731
    return result.obs, {
        **result.info,
        "reward": result.reward,
        "action": decision.action.action,
        "param": squeeze(decision.action.param),
        "beta": decision.beta,
        "sigma": squeeze(decision.sigma),
        "prob": decision.probs,
        "theta": squeeze(theta),
        "td_error": update.td_error,
        "q_error": update.q_error,
        "q": update.q,
        "value": update.value,
        **{tag.replace("/", "_"): value for tag, value in explorer.stats().items()},
    }


def _chunk(agent, explorer, env, obs, draws, a_stars, mu_stars):
    """``len(draws)`` transitions unrolled (the body of a compiled call); the records stacked ``[k, R, ...]``."""
    records = []
    for i, drawn in enumerate(draws):
        obs, values = transition(agent, explorer, env, obs, Drawn(drawn), (a_stars[i], mu_stars[i]))
        records.append(values)
    return obs, {name: torch.stack([r[name] for r in records]) for name in records[0]}


class NonFiniteError(FloatingPointError):
    """A value of the learning state became NaN or infinite; the message names tensor, run and step."""


class Interrupted(Exception):
    """The run was stopped by SIGINT or SIGTERM after saving everything; carries what is needed to resume."""

    def __init__(self, out_dir: Path, step: int, steps: int, signum: int):
        super().__init__(f"interrupted by signal {signum} at step {step} of {steps}")
        self.out_dir, self.step, self.steps, self.signum = out_dir, step, steps, signum

    @property
    def resume_command(self) -> str:
        return f"python -m torchparam.run resume={self.out_dir} steps={self.steps}"


def build_experiment(cfg: DictConfig) -> Experiment:
    """Compose environment, agent and explorer from a config (``cfg.runs`` runs on ``cfg.device``)."""
    check_run_config(cfg)
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))  # tiny ops: one thread beats a pool that must wake up
    # Softmax probabilities of confident runs fall below 1.2e-38 (a quarter of them for meta at
    # R=1000) and subnormal arithmetic is slow on x86; flushing changes no action (docs/PERFORMANCE.md)
    torch.set_flush_denormal(bool(cfg.flush_denormal))
    device = torch.device(cfg.device)
    generator = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
    grid = {f"{group}.{key}": values for group, keys in to_container(cfg.sweep).items() for key, values in keys.items()}
    combos = sweep.combinations(grid)
    runs = int(cfg.runs) * len(combos)
    env = build(cfg.env, runs=runs, device=device)
    agent = build(cfg.agent, runs=runs, obs_dim=env.obs_dim, space=env.space, generator=generator).to(device)
    explorer = build(cfg.explorer, runs=runs, num_actions=env.space.num_actions,
                     num_params=env.space.num_params).to(device)
    if device.type != "cpu":
        generator = torch.Generator(device=device).manual_seed(int(cfg.seed))
    recorder = Recorder(runs, int(cfg.steps), keep=cfg.metrics.keep, quantiles=list(cfg.metrics.quantiles),
                        quantiles_of=list(cfg.metrics.quantiles_of), drop=list(cfg.metrics.drop))
    exp = Experiment(env, agent, explorer, int(cfg.steps), generator, recorder=recorder, compile=int(cfg.compile))
    exp.check_finite = bool(cfg.check_finite)
    exp.per_run = sweep.apply({"agent": agent, "explorer": explorer}, combos, int(cfg.runs)) if grid else {}
    return exp


def summarize(arrays: dict[str, np.ndarray], cfg: DictConfig, steps_done: int) -> dict[str, Any]:
    """Headline numbers: mean engagement (or reward) per schedule phase and overall, with sd over runs.

    Episodic tasks (``episode_return`` recorded) report the mean return of the episodes that ended;
    multi-context tasks (``context`` recorded) add the mean engagement per context.
    """
    key = "engagement" if "engagement" in arrays else "episode_return" if "episode_return" in arrays else "reward"
    if steps_done == 0 or key not in arrays:  # failed before the first step was recorded
        return {"runs": int(cfg.runs), "steps_done": steps_done, "metric": key}
    values = arrays[key]  # [R, T], or [1, T] (the mean over runs) with metrics.keep=mean
    out: dict[str, Any] = {"runs": run_count(arrays, key), "steps_done": steps_done, "metric": key}
    bounds = [0, steps_done]
    if "optimal_action" in arrays:
        bounds = [0, *plots.switch_steps(arrays["optimal_action"], arrays["optimal_param"]), steps_done]
    with warnings.catch_warnings():  # runs without a finished episode stay NaN quietly
        warnings.simplefilter("ignore", RuntimeWarning)
        means = per_run_means(arrays, key, bounds, nan=key == "episode_return")
        per_run = means.per_run
        out[f"mean_{key}"] = float(np.nanmean(per_run))
        out[f"sd_{key}_over_runs"] = float(np.nanstd(per_run))
        if key == "episode_return":
            last = values[:, -max(steps_done // 10, 1):]
            out["episodes"] = means.finite
            out["mean_episode_return_last_tenth"] = float(np.nanmean(last))
            lengths = arrays.get("episode_length")
            if lengths is not None and (lengths > 0).any():
                out["mean_episode_length"] = float(lengths[lengths > 0].mean())
    if "context" in arrays and "segment_start" not in arrays:  # per-run contexts (not kept by metrics.keep=mean)
        contexts = arrays["context"]
        out["contexts"] = [
            {"context": int(c), "steps": int((contexts == c).sum()), f"mean_{key}": float(values[contexts == c].mean()),
             f"sd_{key}_over_runs": float(np.std([values[r][contexts[r] == c].mean() for r in range(len(values))
                                                  if (contexts[r] == c).any()]))}
            for c in np.unique(contexts)
        ]
    if "optimal_action" in arrays:
        out["phases"] = [
            {"start": a, "stop": b, "action": f"a{int(arrays['optimal_action'][a]) + 1}",
             "param": float(arrays["optimal_param"][a]),
             f"mean_{key}": mean, f"sd_{key}_over_runs": float(phase.std())}
            for a, b, phase, mean in zip(bounds[:-1], bounds[1:], means.per_phase, means.phase_mean)
        ]
    sweep_keys = [k for k in arrays if k.startswith("sweep_")]
    if sweep_keys:
        table = np.stack([arrays[k] for k in sweep_keys], 1)
        combos, index = np.unique(table, axis=0, return_inverse=True)
        rows = [{"values": {k[len("sweep_"):]: float(f"{v:.7g}") for k, v in zip(sweep_keys, combo)},
                 "runs": int((index == i).sum()), f"mean_{key}": float(per_run[index == i].mean()),
                 f"sd_{key}_over_runs": float(per_run[index == i].std())} for i, combo in enumerate(combos)]
        out["sweep"] = sorted(rows, key=lambda row: -row[f"mean_{key}"])
    container = to_container(cfg)
    out["config"] = {k: container[k] for k in ("seed", "runs", "steps", "device")}
    out["config"].update({group: container[group] for group in ("env", "agent", "explorer")})
    return out


def resume_config(cfg: DictConfig, state: dict[str, Any]) -> DictConfig:
    """The checkpointed run's config, with the keys a resume may change taken from ``cfg``."""
    saved = OmegaConf.create(state["config"])
    if cfg.steps <= state["t"]:
        raise ConfigError(f"resume: steps must exceed the {state['t']} steps already done, got steps={cfg.steps}")
    for key in ("steps", "progress", "flush_every", "checkpoint", "checkpoint_every", "resume"):
        saved[key] = cfg[key]
    return saved


def run_experiment(cfg: DictConfig, out_dir: Path) -> dict[str, Any]:
    """Run a configured experiment (or resume one) and write its artifacts into ``out_dir``.

    Whatever happens inside the loop, everything recorded up to the last step is written
    (``metrics.npz``, ``summary.json``, TensorBoard, the figure, a checkpoint) before the error
    propagates; a failure also writes ``error.txt``. SIGINT and SIGTERM stop the loop cleanly and
    raise :class:`Interrupted`.

    Returns:
        The summary (also written to ``summary.json``).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        state = load_checkpoint(Path(cfg.resume) / CHECKPOINT) if cfg.resume else None
        if state is not None:
            cfg = resume_config(cfg, state)
        exp = build_experiment(cfg)
        if state is not None:
            restore(exp, state)
    except BaseException as error:
        write_failure(out_dir, error)
        raise
    config_yaml = OmegaConf.to_yaml(cfg, resolve=True)
    dashboard = Dashboard(out_dir / "tb", exp.env.space.num_actions)
    if state is None:
        dashboard.add_config(config_yaml)
    dashboard.written = state["tb_written"] if state is not None else 0
    quiet = not cfg.progress or not sys.stderr.isatty()
    failure: BaseException | None = None
    with _signals_as_interrupts() as signals:
        try:
            with tqdm(total=exp.steps, initial=exp.t, disable=quiet, desc="torchparam", unit="step") as bar:
                while exp.t < exp.steps:
                    exp.step()
                    bar.update()
                    if cfg.checkpoint and cfg.checkpoint_every and exp.t % cfg.checkpoint_every == 0:
                        save_checkpoint(out_dir / CHECKPOINT, exp, config_yaml, exp.t)
                        dashboard.write(exp.recorder.arrays(exp.t, copy=False), exp.t)
                    elif exp.t % cfg.flush_every == 0 and not (cfg.checkpoint and cfg.checkpoint_every):
                        dashboard.write(exp.recorder.arrays(exp.t, copy=False), exp.t)
        except BaseException as error:
            failure = error
        finally:
            if cfg.checkpoint:
                save_checkpoint(out_dir / CHECKPOINT, exp, config_yaml, exp.t)
            summary = write_artifacts(exp, cfg, out_dir, dashboard, status="ok" if failure is None else "failed")
    if failure is None:
        return summary
    if isinstance(failure, KeyboardInterrupt):
        summary["status"] = "interrupted"
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        raise Interrupted(out_dir, exp.t, exp.steps, signals.received or signal.SIGINT) from failure
    write_failure(out_dir, failure)
    raise failure


def write_failure(out_dir: Path, error: BaseException) -> None:
    """``error.txt``: the exception's type and message on the first line, then the traceback."""
    lines = traceback.format_exception(type(error), error, error.__traceback__)
    (Path(out_dir) / "error.txt").write_text(f"{type(error).__name__}: {error}\n\n" + "".join(lines))


class _signals_as_interrupts:
    """Turn SIGTERM into KeyboardInterrupt for the loop's duration (SIGINT already is one)."""

    def __init__(self):
        self.received: int | None = None
        self.previous: Any = None

    def _handle(self, signum, frame):
        self.received = signum
        raise KeyboardInterrupt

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


def write_artifacts(exp: Experiment, cfg: DictConfig, out_dir: Path, dashboard: Dashboard,
                    status: str = "ok") -> dict[str, Any]:
    """Save ``metrics.npz``, ``summary.json``, the TensorBoard tail and ``figures/run.png`` of steps done."""
    arrays = {**exp.recorder.arrays(exp.t, copy=False), **exp.per_run}  # read-only views: no second copy
    save_npz(out_dir / "metrics.npz", arrays)
    summary = {"status": status, **summarize(arrays, cfg, exp.t)}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    try:
        dashboard.write(arrays, exp.t)
        metric = summary.get("metric", "engagement")
        if status == "ok" and f"mean_{metric}" in summary:  # finished runs only: interrupted ones log at their resume
            dashboard.add_hparams(run_hparams(to_container(cfg)), {f"summary/mean_{metric}": summary[f"mean_{metric}"]})
        missing = [k for k in plots.RUN_FIGURE_NEEDS if k not in arrays]
        if cfg.figure and exp.t > 0 and missing:
            logging.getLogger("torchparam").warning("figure skipped: metrics.drop removed %s", missing)
        elif cfg.figure and exp.t > 0:
            fig = plots.run_figure(arrays, title=f"{cfg.explorer._target_.rsplit('.', 1)[-1]}, {exp.env.runs} runs")
            dashboard.add_figure("figures/run", fig)
            plots.save(fig, out_dir / "figures" / "run.png")
    finally:
        dashboard.close()
    return summary
