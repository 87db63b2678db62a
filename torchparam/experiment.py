"""R runs of one agent, explorer and task stepping in lockstep, and the hooks that let sinks watch them."""

from __future__ import annotations

import copy
from collections.abc import Iterable
from typing import Any, Protocol, cast

import numpy as np
import torch

from torchparam.agent import ParamActorCritic
from torchparam.envs.base import ScheduledTask, TensorEnv
from torchparam.errors import ConfigError
from torchparam.explore.base import ExplorationModule, Transition, copy_derived
from torchparam.functional import Drawn
from torchparam.recorder import Recorder


class Sink:
    """Something that watches an experiment: a recorder's reader, a guard, a dashboard, a checkpointer.

    The experiment calls :meth:`on_start` once before its first step, :meth:`on_steps` after every
    call of its stepper (one step, or ``k`` compiled steps); the application calls :meth:`on_end`
    once when the loop is over, however it ended. Hooks may raise to stop the run: the error
    reaches the caller of :meth:`Experiment.step`, and ``on_end`` still runs. The shape follows
    Stable-Baselines3's callbacks: the loop knows only this interface.
    """

    def on_start(self, exp: Experiment) -> None:
        """Before the first step of this process (also after a resume)."""

    def on_steps(self, exp: Experiment, t0: int, n: int) -> None:
        """Steps ``[t0, t0 + n)`` were taken and recorded; ``exp.t == t0 + n``."""

    def on_end(self, exp: Experiment, status: str) -> None:
        """The loop is over: ``status`` is ``"ok"``, ``"failed"`` or ``"interrupted"``."""


class Stepper(Protocol):
    """Advances an experiment by some steps, records them and moves ``exp.t``; returns how many."""

    def __call__(self, exp: Experiment) -> int: ...


class EagerStepper:
    """One step per call, op by op (the default)."""

    def __init__(self) -> None:
        self._scheduled: tuple[object, bool] | None = None  # (env, is it a ScheduledTask): checked once

    def __call__(self, exp: Experiment) -> int:
        if self._scheduled is None or self._scheduled[0] is not exp.env:
            self._scheduled = (exp.env, isinstance(exp.env, ScheduledTask))  # a Protocol check costs ~10 us
        if self._scheduled[1]:
            a_star, mu_star = cast(ScheduledTask, exp.env).optimal(exp.t)
            exp.recorder.record_shared(exp.t, {"optimal_action": a_star, "optimal_param": float(mu_star)})
        exp.obs, values = transition(exp.agent, exp.explorer, exp.env, exp.obs, exp.generator)
        exp.recorder.record(exp.t, values)
        exp.t += 1
        return 1


class CompiledStepper:
    """``k`` steps per call through one ``torch.compile``-d function of ``k`` unrolled steps.

    It pays where a step is many tiny operations (few runs). The random numbers of ``k`` steps are
    drawn first, from the same generator in the same order as ``k`` eager steps would draw them
    (:class:`~torchparam.functional.Drawn`), so actions and generator state match an eager run and
    floats match it to the last bits (fused arithmetic). The task must be a
    :class:`~torchparam.envs.base.ScheduledTask`; steps that do not fill a whole chunk aligned on
    multiples of ``k`` run eagerly. The first call compiles for a minute or so.

    Randomness rule for code that runs inside it: draw only through
    :func:`torchparam.functional.draw` with the generator you are handed, never from a global RNG,
    and draw the same tensors on every step (the dry run below records which).
    """

    def __init__(self, k: int, env: TensorEnv):
        if not isinstance(env, ScheduledTask):
            raise ConfigError(f"compile={k} needs a scheduled task (optimal(t), respond(action, a_star, mu_star), "
                              f"advance(k)), such as the engagement task; got {type(env).__name__}")
        self.k = int(k)
        self.eager = EagerStepper()
        self._compiled = torch.compile(_chunk, dynamic=False)
        self._plan: list | None = None

    def __call__(self, exp: Experiment) -> int:
        k, t0, env = self.k, exp.t, exp.env
        task = cast(ScheduledTask, env)  # checked in the constructor
        if t0 % k or t0 + k > exp.steps:
            return self.eager(exp)
        if self._plan is None:  # which random tensors a step draws: a dry run on copies
            agent, explorer, scratch = copy.deepcopy((exp.agent, exp.explorer, env))
            plan = Drawn(None)
            transition(agent, explorer, scratch, exp.obs, plan, task.optimal(t0))
            self._plan = plan.asked
            copy_derived(explorer, exp.explorer)  # the values it derived from its buffers
        optimal = [task.optimal(t) for t in range(t0, t0 + k)]
        for t, (a_star, mu_star) in enumerate(optimal, start=t0):
            exp.recorder.record_shared(t, {"optimal_action": a_star, "optimal_param": float(mu_star)})
        device = exp.obs.device
        a_stars = torch.tensor([a for a, _ in optimal], device=device)
        mu_stars = torch.tensor([float(m) for _, m in optimal], device=device)
        draws = Drawn.ahead(self._plan, k, exp.generator)
        exp.obs, chunks = self._compiled(exp.agent, exp.explorer, env, exp.obs, draws, a_stars, mu_stars)
        task.advance(k)  # respond() leaves the task's clock to its caller
        exp.recorder.record_chunk(t0, chunks)
        exp.t += k
        return k


class Experiment:
    """R runs of one agent, explorer and environment advancing in lockstep.

    Args:
        env: a batched environment.
        agent: the parameterized actor-critic.
        explorer: the exploration controller.
        steps: T, the number of steps to record.
        generator: the one source of randomness of all R runs.
        recorder: where the trajectories go (default: a :class:`~torchparam.recorder.Recorder`
            keeping every run's values).
        stepper: how steps are taken (default :class:`EagerStepper`; :class:`CompiledStepper`).
        sinks: what watches the steps, called in order (default: a
            :class:`~torchparam.guard.FiniteGuard` alone; pass ``()`` for none).

    Entry t of the records describes step t.

    >>> import torch
    >>> from torchparam import EngagementTask, FixedExplorer, ParamActorCritic
    >>> g = torch.Generator().manual_seed(0)
    >>> env = EngagementTask(runs=2)
    >>> agent = ParamActorCritic(runs=2, obs_dim=env.obs_dim, space=env.space, generator=g)
    >>> exp = Experiment(env, agent, FixedExplorer(2, 6, 1), steps=3, generator=g)
    >>> for _ in range(3):
    ...     exp.step()
    >>> exp.recorder.arrays()["engagement"].shape
    (2, 3)
    """

    def __init__(self, env: TensorEnv, agent: ParamActorCritic, explorer: ExplorationModule, steps: int,
                 generator: torch.Generator, recorder: Recorder | None = None, stepper: Stepper | None = None,
                 sinks: Iterable[Sink] | None = None):
        from torchparam.guard import FiniteGuard

        self.env, self.agent, self.explorer, self.generator = env, agent, explorer, generator
        self.recorder = Recorder(env.runs, steps) if recorder is None else recorder
        self.steps = steps
        self.obs = env.reset(generator)
        self.t = 0
        self.stepper: Stepper = EagerStepper() if stepper is None else stepper
        self.sinks: list[Sink] = [FiniteGuard()] if sinks is None else list(sinks)
        self.per_run: dict[str, np.ndarray] = {}  # [R] arrays saved beside the trajectories (sweep values)
        self._started = False

    @torch.no_grad()
    def step(self) -> None:
        """Advance every run by one step (a chunk of steps with a compiled stepper), record it, tell the sinks."""
        if self.t >= self.steps:
            raise RuntimeError(f"Experiment.step: all {self.steps} steps are done (the recorder holds no more); "
                               "build the experiment with more steps, or resume it with a larger `steps`")
        if not self._started:
            self._started = True
            for sink in self.sinks:
                sink.on_start(self)
        t0 = self.t
        n = self.stepper(self)
        for sink in self.sinks:
            sink.on_steps(self, t0, n)

    def end(self, status: str) -> list[BaseException]:
        """Call every sink's :meth:`Sink.on_end`, each even if an earlier one failed; the errors, in order."""
        errors: list[BaseException] = []
        for sink in self.sinks:
            try:
                sink.on_end(self, status)
            except Exception as error:  # one sink's failure must not stop the others from saving
                errors.append(error)
        return errors

    def sink(self, kind: type) -> Any:
        """The first sink of a type, or None."""
        return next((s for s in self.sinks if isinstance(s, kind)), None)


def transition(agent: ParamActorCritic, explorer: ExplorationModule, env: TensorEnv, obs: torch.Tensor,
               generator: torch.Generator | Drawn | None, optimal: tuple | None = None) -> tuple[torch.Tensor, dict]:
    """One step of every run: act, step the task, observe, learn; the next observation and what to record.

    Args:
        optimal: ``(a_star, mu_star)`` to respond to instead of calling ``env.step`` (compiled steps).
    """
    # a Drawn stands in for the generator: it hands out numbers drawn beforehand (compiled steps)
    source = cast("torch.Generator | None", generator)
    decision, theta = agent.act(obs, explorer, source)
    if optimal is None:
        result = env.step(decision.action, source)
    else:
        result = cast(ScheduledTask, env).respond(decision.action, *optimal)
    explorer.observe(Transition(obs, decision.action, result.reward, result.next_obs,
                                result.terminated, result.truncated))
    update = agent.update(obs, decision.action, result.reward, result.next_obs, result.terminated, theta=theta,
                          center=decision.center, truncated=result.truncated)
    one = env.space.num_params == 1
    return result.obs, {
        **result.info,
        "reward": result.reward,
        "action": decision.action.action,
        "param": decision.action.param.squeeze(-1) if one else decision.action.param,
        "beta": decision.beta,
        "sigma": decision.sigma.squeeze(-1) if one else decision.sigma,
        "prob": decision.probs,
        "theta": theta.squeeze(-1) if one else theta,
        "td_error": update.td_error,
        "q_error": update.q_error,
        "q": update.q,
        "value": update.value,
        **{stat_name(tag): value for tag, value in explorer.stats().items()},
    }


def stat_name(tag: str) -> str:
    """The metrics.npz name of an explorer statistic: its TensorBoard tag with ``/`` as ``_``."""
    return tag.replace("/", "_")


def _chunk(agent, explorer, env, obs, draws, a_stars, mu_stars):
    """``len(draws)`` transitions unrolled (the body of a compiled call); the records stacked ``[k, R, ...]``."""
    records = []
    for i, drawn in enumerate(draws):
        obs, values = transition(agent, explorer, env, obs, Drawn(drawn), (a_stars[i], mu_stars[i]))
        records.append(values)
    return obs, {name: torch.stack([r[name] for r in records]) for name in records[0]}
