"""``check_env``: roll a tensor environment with random actions and check that it keeps the TensorEnv contract."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from torchparam.checks import integer
from torchparam.envs.base import StepResult, TensorEnv
from torchparam.spaces import ParamAction, ParamActionSpace


class EnvCheckError(AssertionError):
    """An environment broke a promise of :class:`~torchparam.envs.base.TensorEnv`; the message says which."""


def check_env(env: TensorEnv, steps: int = 8, seed: int = 0) -> None:
    """Check a :class:`~torchparam.envs.base.TensorEnv` the way Gymnasium's ``check_env`` and TorchRL's
    ``check_env_specs`` check theirs, so a new task fails here rather than deep inside a run.

    The env is rolled for ``steps`` steps with actions drawn uniformly from its space, three times:

    1. shapes and dtypes: ``reset`` gives ``[R, obs_dim]`` floats; every :class:`StepResult` has
       ``obs`` and ``next_obs`` ``[R, obs_dim]`` floats, finite ``reward`` ``[R]`` floats,
       ``terminated`` and ``truncated`` ``[R]`` bools, and ``info`` tensors that lead with ``R``;
    2. determinism: a second roll from ``reset`` with generators seeded alike (and the global RNG
       seeded differently) gives the same tensors, bit for bit (NaN equal to NaN);
    3. checkpoints: ``state_dict`` holds tensors, and ``load_state_dict`` of a state saved half way
       (with the generators' states) continues exactly as the first roll did. An env whose
       ``state_dict`` is empty declares that it cannot resume (a Gymnasium adapter); this part is
       then skipped.

    The global RNG is left as it was found. The env is left after a roll (``reset`` it before use).

    Args:
        env: the environment; its generators live on the device of ``env.space.low``.
        steps: steps per roll (>= 2, so that the checkpoint lands between steps).
        seed: seed of the action and environment generators.

    Raises:
        EnvCheckError: an ``AssertionError`` naming the env, the call and what was expected and what came.
        ConfigError: ``steps`` or ``seed`` is not an integer in range.

    >>> from torchparam.envs.engagement import EngagementTask
    >>> check_env(EngagementTask(3), steps=4)
    """
    steps = integer("check_env: steps", steps, ge=2)
    seed = integer("check_env: seed", seed, ge=0)
    name = type(env).__name__
    _check_attributes(env, name)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(1)
        first = _roll(env, steps, seed, name)
        torch.manual_seed(2)
        second = _roll(env, steps, seed, name)
    _same(first, second, f"check_env({name}): two rolls from reset with the same seed differ (randomness must come "
                         "only from the generator handed in, and reset must restore the initial state)")
    _check_resume(env, steps, seed, name, first)


def _check_attributes(env: Any, name: str) -> None:
    if not isinstance(env, TensorEnv):
        raise EnvCheckError(f"check_env: env must be a TensorEnv, got {name}")
    if not isinstance(getattr(env, "space", None), ParamActionSpace):
        raise EnvCheckError(f"check_env({name}): env.space must be a ParamActionSpace, got "
                            f"{type(getattr(env, 'space', None)).__name__}")
    for key in ("runs", "obs_dim"):
        value = getattr(env, key, None)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise EnvCheckError(f"check_env({name}): env.{key} must be a positive integer, got {value!r}")


def _generators(env: TensorEnv, seed: int) -> tuple[torch.Generator, torch.Generator]:
    device = env.space.low.device
    return (torch.Generator(device=device).manual_seed(seed), torch.Generator(device=device).manual_seed(seed + 1))


def _random_action(space: ParamActionSpace, runs: int, generator: torch.Generator) -> ParamAction:
    device = space.low.device
    action = torch.randint(space.num_actions, (runs,), generator=generator, device=device)
    return ParamAction(action, space.uniform_sample(action, generator))


def _roll(env: TensorEnv, steps: int, seed: int, name: str, resume_at: int | None = None) -> list:
    """``[obs, result_1, ..., result_steps]``; with ``resume_at``, also the state after that many steps."""
    act_gen, env_gen = _generators(env, seed)
    obs = env.reset(env_gen)
    _check_obs(obs, env, f"check_env({name}): reset()")
    out: list = [obs.clone()]
    for i in range(steps):
        if resume_at == i:
            out.append(({k: v.clone() if isinstance(v, Tensor) else v for k, v in env.state_dict().items()},
                        act_gen.get_state(), env_gen.get_state()))
        result = env.step(_random_action(env.space, env.runs, act_gen), env_gen)
        _check_result(result, env, f"check_env({name}): step() #{i + 1}")
        out.append(_copy(result))
    return out


def _copy(result: StepResult) -> StepResult:
    """A copy the env cannot change later (an env may hand out its own buffers)."""
    return StepResult(result.obs.clone(), result.reward.clone(), result.terminated.clone(), result.truncated.clone(),
                      result.next_obs.clone(), {k: v.clone() for k, v in result.info.items()})


def _check_obs(obs: Any, env: TensorEnv, where: str) -> None:
    shape = (env.runs, env.obs_dim)
    if not isinstance(obs, Tensor) or tuple(obs.shape) != shape or not obs.is_floating_point():
        raise EnvCheckError(f"{where}: the observation must be a {list(shape)} float tensor, got {_describe(obs)}")
    if not bool(torch.isfinite(obs).all()):
        raise EnvCheckError(f"{where}: the observation must be finite, got {obs.tolist()}")


def _check_result(result: Any, env: TensorEnv, where: str) -> None:
    if not isinstance(result, StepResult):
        raise EnvCheckError(f"{where} must return a StepResult, got {type(result).__name__}")
    runs = env.runs
    _check_obs(result.obs, env, f"{where}.obs")
    _check_obs(result.next_obs, env, f"{where}.next_obs")
    reward = result.reward
    if not isinstance(reward, Tensor) or tuple(reward.shape) != (runs,) or not reward.is_floating_point():
        raise EnvCheckError(f"{where}.reward must be a [{runs}] float tensor, got {_describe(reward)}")
    if not bool(torch.isfinite(reward).all()):
        raise EnvCheckError(f"{where}.reward must be finite, got {reward.tolist()}")
    for key in ("terminated", "truncated"):
        flag = getattr(result, key)
        if not isinstance(flag, Tensor) or tuple(flag.shape) != (runs,) or flag.dtype != torch.bool:
            raise EnvCheckError(f"{where}.{key} must be a [{runs}] bool tensor, got {_describe(flag)}")
    if not isinstance(result.info, dict):
        raise EnvCheckError(f"{where}.info must be a dict of tensors, got {type(result.info).__name__}")
    for key, value in result.info.items():
        if not isinstance(value, Tensor) or value.ndim < 1 or value.shape[0] != runs:
            raise EnvCheckError(f"{where}.info[{key!r}] must be a tensor leading with R = {runs}, "
                                f"got {_describe(value)}")


def _check_resume(env: TensorEnv, steps: int, seed: int, name: str, first: list) -> None:
    half = steps // 2
    rolled = _roll(env, steps, seed, name, resume_at=half)
    state, act_state, env_state = rolled.pop(half + 1)
    for key, value in state.items():
        if not isinstance(value, Tensor):
            raise EnvCheckError(f"check_env({name}): state_dict()[{key!r}] must be a tensor, got {_describe(value)}")
    if not state:
        return  # the env cannot resume (documented by an empty state_dict)
    env.load_state_dict(state)
    act_gen, env_gen = _generators(env, seed)
    act_gen.set_state(act_state)
    env_gen.set_state(env_state)
    resumed = [_copy(env.step(_random_action(env.space, env.runs, act_gen), env_gen)) for _ in range(half, steps)]
    _same(first[half + 1:], resumed, f"check_env({name}): after load_state_dict of the state of step {half}, "
                                     "the steps differ from the first roll's")


def _same(a: Any, b: Any, message: str) -> None:
    if not _equal(a, b):
        raise EnvCheckError(message)


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, Tensor):
        if not isinstance(b, Tensor) or a.shape != b.shape or a.dtype != b.dtype:
            return False
        if a.is_floating_point():
            return bool(((a == b) | (torch.isnan(a) & torch.isnan(b))).all())
        return torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    return a == b


def _describe(x: Any) -> str:
    if isinstance(x, Tensor):
        return f"{list(x.shape)} {x.dtype}"
    return type(x).__name__
