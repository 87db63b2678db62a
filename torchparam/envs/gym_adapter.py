"""Gymnasium environments with parameterized action spaces as batched TensorEnvs, and parameter rescaling."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, cast

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv
from torch import Tensor

from torchparam.checks import Number, choice, integer, optional
from torchparam.envs.base import StepResult, TensorEnv, flag
from torchparam.errors import ConfigError
from torchparam.spaces import ParamAction, ParamActionSpace

VECTORIZATIONS = ("sync", "async")
SUPPORTED = ("Tuple(Discrete(K), Tuple(Box, ..., Box)) with K one-dimensional boxes (the parameters of each action), "
             "Tuple(Discrete(K), Box) (parameters shared by all actions) or OneOf((Box, ..., Box))")
#: Padding bounds of the unused parameter slots of actions with fewer parameters than the widest one.
PAD_LOW, PAD_HIGH = -1.0, 1.0


class ActionLayout:
    """How a Gymnasium parameterized action space maps to a :class:`ParamActionSpace` and back.

    Every action k of the K discrete actions owns ``sizes[k]`` parameters; P is the widest. Actions
    with fewer parameters pad theirs with unused slots bounded by ``[-1, 1]``.

    Args:
        space: the Gymnasium action space of one environment.

    Raises:
        ValueError: the space is not one of the supported forms; the message names the space found.

    >>> layout = ActionLayout(spaces.OneOf((spaces.Box(0, 1, (2,)), spaces.Box(-5, 5, (1,)))))
    >>> layout.param_space.num_actions, layout.param_space.num_params, layout.kind
    (2, 2, 'oneof')
    """

    def __init__(self, space: spaces.Space):
        self.space = space
        if isinstance(space, spaces.OneOf):
            self.kind, boxes = "oneof", list(space.spaces)
        elif (isinstance(space, spaces.Tuple) and len(space.spaces) == 2
              and isinstance(space.spaces[0], spaces.Discrete)):
            k, params = space.spaces[0].n, space.spaces[1]
            if space.spaces[0].start != 0:
                raise ValueError(f"env=gym: the Discrete action of {space} must start at 0, "
                                 f"got start={space.spaces[0].start}")
            if isinstance(params, spaces.Tuple):
                if len(params.spaces) != k:
                    raise ValueError(f"env=gym: {space} has {k} discrete actions but {len(params.spaces)} parameter "
                                     f"spaces; expected {SUPPORTED}")
                self.kind, boxes = "tuple", list(params.spaces)
            elif isinstance(params, spaces.Box):
                self.kind, boxes = "shared", [params] * int(k)
            else:
                raise ValueError(f"env=gym: unsupported action space {space}; expected {SUPPORTED}")
        else:
            raise ValueError(f"env=gym: unsupported action space {space}; expected {SUPPORTED}")
        self.boxes: list[spaces.Box] = []
        for box in boxes:
            if not isinstance(box, spaces.Box) or len(box.shape) != 1:
                raise ValueError(f"env=gym: unsupported parameter space {box} in {space}; every action's parameters "
                                 f"must be a one-dimensional Box; expected {SUPPORTED}")
            if not (np.isfinite(box.low).all() and np.isfinite(box.high).all()):
                raise ValueError(f"env=gym: the parameter space {box} in {space} must have finite bounds")
            self.boxes.append(box)
        self.sizes = [int(b.shape[0]) for b in self.boxes]
        width = max(max(self.sizes), 1)
        low = torch.full((len(self.boxes), width), PAD_LOW)
        high = torch.full((len(self.boxes), width), PAD_HIGH)
        for k, box in enumerate(self.boxes):
            low[k, : self.sizes[k]] = torch.as_tensor(box.low, dtype=torch.float32)
            high[k, : self.sizes[k]] = torch.as_tensor(box.high, dtype=torch.float32)
        self.param_space = ParamActionSpace(low, high, sizes=self.sizes)

    def to_gym(self, action: np.ndarray, param: np.ndarray) -> Any:
        """The batched Gymnasium action of R environments (``action [R]`` int, ``param [R, P]`` float).

        The chosen action's parameters are clipped into its box (in the box's dtype); the other
        actions' parameters, which the environment ignores, are the midpoints of their boxes.
        """
        def fill(k: int) -> np.ndarray:
            box = self.boxes[k]
            values = np.broadcast_to((box.low + box.high) / 2, (len(action), self.sizes[k])).copy()
            mine = action == k
            values[mine] = param[mine, : self.sizes[k]]
            return np.clip(values.astype(box.dtype), box.low, box.high)

        if self.kind == "oneof":
            return tuple((int(a), fill(int(a))[r]) for r, a in enumerate(action))
        kinds = action.astype(np.int64)
        if self.kind == "shared":
            box = self.boxes[0]
            return kinds, np.clip(param[:, : self.sizes[0]].astype(box.dtype), box.low, box.high)
        return kinds, tuple(fill(k) for k in range(len(self.boxes)))


def flat_array(space: spaces.Space, x: Any) -> np.ndarray:
    """``spaces.flatten(space, x)`` of a space that flattens to a Box, which is then an array."""
    return cast(np.ndarray, spaces.flatten(space, x))


class ObservationLayout:
    """Flattens a batch of Gymnasium observations into ``[R, S]`` float features.

    A Box is flattened, a Discrete becomes a one-hot vector, and Tuple, Dict, MultiDiscrete and
    MultiBinary spaces are flattened with ``gymnasium.spaces.flatten``.

    Raises:
        ValueError: the space cannot be flattened to a fixed-size vector (Graph, Sequence, ...).
    """

    def __init__(self, space: spaces.Space):
        self.space = space
        try:
            flat = spaces.flatten_space(space)
        except (NotImplementedError, TypeError, ValueError):
            flat = None
        if not isinstance(flat, spaces.Box):
            raise ValueError(f"env=gym: unsupported observation space {space}; expected one that flattens to a "
                             "fixed-size vector (Box, Discrete, MultiDiscrete, MultiBinary, Text, or Tuple/Dict "
                             "of those)")
        self.dim = int(flat.shape[0])

    def __call__(self, batch: Any, runs: int) -> np.ndarray:
        if isinstance(self.space, spaces.Box):
            return np.asarray(batch, dtype=np.float32).reshape(runs, -1)
        if isinstance(self.space, spaces.Discrete):
            return np.eye(self.space.n, dtype=np.float32)[np.asarray(batch) - self.space.start]
        batched = gymnasium.vector.utils.batch_space(self.space, runs)
        items = gymnasium.vector.utils.iterate(batched, batch)
        return np.stack([flat_array(self.space, item) for item in items]).astype(np.float32)


class ScaledParams(TensorEnv):
    """Exposes every parameter of a TensorEnv on ``[-1, 1]`` and maps it affinely to the env's bounds.

    Learners and explorers see one scale for all parameters (Platform's run, hop and leap cover
    [0, 30], [0, 720] and [0, 430]), as MP-DQN and P-DQN do. Everything else passes through.

    Args:
        env: the wrapped environment (a continuous parameter space).

    >>> from torchparam.envs.platform import BatchedPlatform
    >>> env = ScaledParams(BatchedPlatform(1))
    >>> env.native(torch.tensor([1]), torch.tensor([[1.0]]))
    tensor([[720.]])
    """

    def __init__(self, env: TensorEnv):
        if env.space.grid is not None:
            raise ValueError("ScaledParams: the wrapped environment's parameters lie on a grid; rescaling needs "
                             "continuous parameters")
        self.env, self.runs, self.obs_dim = env, env.runs, env.obs_dim
        self._low, self._high = env.space.low, env.space.high
        self.space = ParamActionSpace(-torch.ones_like(self._low), torch.ones_like(self._high), sizes=env.space.sizes)

    def native(self, action: Tensor, param: Tensor) -> Tensor:
        """The wrapped env's parameters of ``param`` given on ``[-1, 1]`` (clipped into the bounds)."""
        low, high = self._low.to(param.device)[action], self._high.to(param.device)[action]
        value = low + (param.clamp(-1.0, 1.0) + 1.0) * 0.5 * (high - low)
        return torch.minimum(torch.maximum(value, low), high)

    def reset(self, generator: torch.Generator | None = None) -> Tensor:
        return self.env.reset(generator)

    def step(self, action: ParamAction, generator: torch.Generator | None = None) -> StepResult:
        self.space.check(action.action, action.param, self.runs)
        return self.env.step(ParamAction(action.action, self.native(action.action, action.param)), generator)

    def state_dict(self) -> dict[str, Tensor]:
        return self.env.state_dict()

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.env.load_state_dict(state)


class GymAdapter(TensorEnv):
    """R copies of a Gymnasium environment (its vector API) as a batched :class:`TensorEnv`.

    The environment's action space must be ``Tuple(Discrete(K), Tuple(Box, ..., Box))`` (one box
    per action, as Platform), ``Tuple(Discrete(K), Box)`` (one box shared by all actions) or
    ``OneOf((Box, ..., Box))``; see :class:`ActionLayout`. Observations are flattened
    (:class:`ObservationLayout`). The copies run in a ``SyncVectorEnv`` (or ``AsyncVectorEnv``)
    with Gymnasium's same-step autoreset, so :attr:`StepResult.obs` is the reset observation of
    a copy whose episode ended and :attr:`StepResult.next_obs` its true final observation
    (``final_obs``), the one TD targets bootstrap from after a truncation.

    Seeding: copy i is reset with seed ``seed + i``; with ``seed=None`` the seed is drawn from the
    generator handed to the first :meth:`reset`. ``info`` holds ``episode_return`` (``[R]``, the
    return of an episode that ended in this step, NaN elsewhere) and ``episode_length`` (its steps,
    0 elsewhere). :attr:`last_info` keeps the vector environment's own info of the last step, as
    Gymnasium lays it out (``final_info`` holds the ended copies' last infos), for diagnoses that read
    what the task reports (Goal's ``outcome``: ``examples/goal_outcomes.py``). Checkpoints cannot hold a
    Gymnasium environment's state: a resumed run starts new episodes.

    Args:
        runs: R, the number of copies.
        id: the registered environment id (``gymnasium.make``), for example ``"torchparam/Platform-v0"``.
        make_kwargs: keyword arguments for ``gymnasium.make``.
        max_episode_steps: a time limit to add (``None``: the registered one).
        vectorization: ``"sync"`` (one process) or ``"async"`` (one process per copy).
        seed: base seed of the copies, or ``None`` (drawn from the generator).
        rescale: expose every parameter on ``[-1, 1]`` (mapped affinely to the box).
        scale_obs: map every observation entry with finite bounds affinely onto ``[-1, 1]`` (MP-DQN's
            ``ScaledStateWrapper``); entries without finite bounds pass as they are.
        device: where the tensors live.

    Raises:
        ValueError: unsupported action or observation spaces (naming the space found).
        ConfigError: an option that cannot work (naming the key, what was expected and what came).

    >>> env = GymAdapter(2, id="torchparam/Platform-v0", seed=0)
    >>> env.space.num_actions, env.space.num_params, env.reset().shape
    (3, 1, torch.Size([2, 9]))
    """

    def __init__(self, runs: int, *, id: str = "torchparam/Platform-v0", make_kwargs: Mapping[str, Any] | None = None,
                 max_episode_steps: int | None = None, vectorization: str = "sync", seed: int | None = None,
                 rescale: bool = False, scale_obs: bool = False, device: str | torch.device = "cpu"):
        runs = integer("runs", runs, ge=1)
        vectorization = choice("env.vectorization", vectorization, VECTORIZATIONS)
        max_episode_steps = optional(Number(integer=True, ge=1), "env.max_episode_steps", max_episode_steps)
        seed = optional(Number(integer=True, ge=0), "env.seed", seed)
        rescale = flag("env.rescale", rescale)
        scale_obs = flag("env.scale_obs", scale_obs)
        if not isinstance(id, str) or not id.strip():
            raise ConfigError(f"env.id must be a Gymnasium environment id (a non-empty string), got {id!r}")
        if make_kwargs is not None and not (isinstance(make_kwargs, Mapping)
                                            and all(isinstance(k, str) for k in make_kwargs)):
            raise ConfigError(f"env.make_kwargs must be null or a mapping of keyword arguments, got {make_kwargs!r}")
        kwargs = dict(make_kwargs or {})
        if max_episode_steps is not None:
            kwargs["max_episode_steps"] = max_episode_steps
        try:
            probe = gymnasium.make(id, **kwargs)
        except gymnasium.error.Error as err:
            raise ConfigError(f"env.id must be a registered Gymnasium environment id, got {id!r} ({err})") from None
        except (TypeError, ValueError) as err:  # the environment's own refusal of a keyword or of its value
            named = [key for key in kwargs if key in str(err)]
            key = named[0] if named else None
            where = ("env.max_episode_steps" if key == "max_episode_steps" and max_episode_steps is not None
                     else f"env.make_kwargs.{key}" if key else "env.make_kwargs")
            raise ConfigError(f"{where}: {id} refused its keyword arguments {kwargs}: {err}") from None
        try:
            self.layout = ActionLayout(probe.action_space)
            self.obs_layout = ObservationLayout(probe.observation_space)
        finally:
            probe.close()
        self._obs_scale: np.ndarray | None = None
        self._obs_shift: np.ndarray | None = None
        if scale_obs:
            flat = cast(spaces.Box, spaces.flatten_space(self.obs_layout.space))  # a Box: ObservationLayout checked
            low, high = np.asarray(flat.low, np.float64), np.asarray(flat.high, np.float64)
            bounded = np.isfinite(low) & np.isfinite(high) & (high > low)
            span = np.where(bounded, high - low, 2.0)
            self._obs_scale = np.where(bounded, 2.0 / span, 1.0).astype(np.float32)
            self._obs_shift = np.where(bounded, -1.0 - 2.0 * low / span, 0.0).astype(np.float32)
        self.runs, self.id, self.seed = runs, id, seed
        self.device = torch.device(device)
        self.obs_dim = self.obs_layout.dim
        self.native_space = self.layout.param_space.to(self.device)
        self.rescale = bool(rescale)
        self.space = (ParamActionSpace(-torch.ones_like(self.native_space.low), torch.ones_like(self.native_space.high),
                                       sizes=self.native_space.sizes)
                      if self.rescale else self.native_space)
        fns: list[Callable[[], gymnasium.Env]] = [lambda: gymnasium.make(id, **kwargs) for _ in range(runs)]
        vector = SyncVectorEnv if vectorization == "sync" else AsyncVectorEnv
        self.vec = vector(fns, autoreset_mode=AutoresetMode.SAME_STEP)
        self._return = torch.zeros(runs, dtype=torch.float64)
        self._length = torch.zeros(runs, dtype=torch.long)
        self._started = False
        self.last_info: dict[str, Any] = {}

    def _tensor(self, array: np.ndarray) -> Tensor:
        return torch.as_tensor(np.asarray(array, dtype=np.float32), device=self.device)

    def _obs(self, array: np.ndarray) -> Tensor:
        """Observations ``[R, S]`` as tensors, scaled onto ``[-1, 1]`` with ``scale_obs``."""
        if self._obs_scale is not None and self._obs_shift is not None:
            array = np.asarray(array, dtype=np.float32) * self._obs_scale + self._obs_shift
        return self._tensor(array)

    def reset(self, generator: torch.Generator | None = None) -> Tensor:
        """Reset every copy (copy i with seed ``seed + i``); returns ``[R, S]`` observations."""
        seed = self.seed
        if seed is None:  # drawn where the generator lives: a CUDA run's generator is on its device
            where = None if generator is None else generator.device
            seed = int(torch.randint(0, 2**31 - 1, (1,), generator=generator, device=where).item())
        obs, self.last_info = self.vec.reset(seed=seed)
        self._return.zero_()
        self._length.zero_()
        self._started = True
        return self._obs(self.obs_layout(obs, self.runs))

    def native(self, action: Tensor, param: Tensor) -> Tensor:
        """The environment's parameters of ``param`` (identity unless ``rescale``)."""
        if not self.rescale:
            return self.native_space.clip(action, param)
        low, high = self.native_space.bounds_of(action)
        return torch.minimum(torch.maximum(low + (param.clamp(-1.0, 1.0) + 1.0) * 0.5 * (high - low), low), high)

    def step(self, action: ParamAction, generator: torch.Generator | None = None) -> StepResult:
        """Step every copy; copies whose episode ended are reset at once (same-step autoreset)."""
        self.space.check(action.action, action.param, self.runs)
        if not self._started:
            self.reset(generator)
        kind = action.action.detach().cpu().numpy()
        param = self.native(action.action, action.param).detach().cpu().double().numpy()
        obs, reward, terminated, truncated, info = self.vec.step(self.layout.to_gym(kind, param))
        self.last_info = info
        obs = self.obs_layout(obs, self.runs)
        next_obs = obs.copy()
        done = np.logical_or(terminated, truncated)
        if done.any():
            mask = np.asarray(info["_final_obs"], dtype=bool)
            final = [info["final_obs"][i] for i in np.flatnonzero(mask)]
            if isinstance(self.obs_layout.space, (spaces.Box, spaces.Discrete)):
                finals = self.obs_layout(np.stack([np.asarray(f) for f in final]), len(final))
            else:
                finals = np.stack([flat_array(self.obs_layout.space, f) for f in final]).astype(np.float32)
            next_obs[mask] = finals
        reward_t = torch.as_tensor(np.asarray(reward, dtype=np.float64))
        self._return += reward_t
        self._length += 1
        done_t = torch.as_tensor(done)
        ep_return = torch.where(done_t, self._return, torch.full_like(self._return, math.nan))
        ep_length = torch.where(done_t, self._length, torch.zeros_like(self._length))
        self._return.masked_fill_(done_t, 0.0)
        self._length.masked_fill_(done_t, 0)
        dev = self.device
        return StepResult(
            self._obs(obs), reward_t.to(dev, torch.float32), torch.as_tensor(terminated, device=dev),
            torch.as_tensor(truncated, device=dev), self._obs(next_obs),
            {"episode_return": ep_return.to(dev, torch.float32), "episode_length": ep_length.to(dev)},
        )

    def close(self) -> None:
        """Close the vector environment (and its worker processes)."""
        self.vec.close()

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        vec = getattr(self, "vec", None)
        if vec is not None:
            try:
                vec.close()
            except Exception:
                pass


def platform(runs: int, *, max_steps: int = 200, noise: bool = True, rescale: bool = True,
             device: str | torch.device = "cpu") -> TensorEnv:
    """``env=platform``: the batched Platform domain, with parameters on ``[-1, 1]`` when ``rescale``.

    Args:
        runs: R.
        max_steps: macro steps before truncation.
        noise: the reference's noise (``False``: deterministic dynamics).
        rescale: wrap in :class:`ScaledParams` (run, hop and leap parameters all on ``[-1, 1]``).
        device: where the state lives.

    >>> platform(2).space.high.flatten().tolist()
    [1.0, 1.0, 1.0]
    """
    from torchparam.envs.platform import BatchedPlatform

    rescale = flag("env.rescale", rescale)
    env = BatchedPlatform(runs, max_steps=max_steps, noise=noise, device=device)
    return ScaledParams(env) if rescale else env
