"""Typed config schemas registered in Hydra's ConfigStore, and the project's one ``instantiate`` helper."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import II, MISSING, DictConfig, OmegaConf

from torchparam.checks import Number, choice, integer, number
from torchparam.errors import ConfigError

__all__ = ["ConfigError", "build", "check_run_config", "register_configs", "to_container"]


@dataclass
class EngagementDynamicsConfig:
    """The engagement dynamics and reward shared by ``env=engagement`` and ``env=multi_context``."""

    reward: str = "paper"
    num_actions: int = 6
    low: float = -100.0
    high: float = 100.0
    e0: float = 5.0
    e_min: float = 0.0
    e_max: float = 10.0
    eta_up: float = 0.1
    eta_down: float = 0.05
    sigma_star: float = 10.0
    lam: float = 0.7
    switch_period: int = 1000


@dataclass
class EngagementEnvConfig(EngagementDynamicsConfig):
    """``env=engagement``: the paper's single-state task (see :class:`torchparam.envs.engagement.EngagementTask`)."""

    _target_: str = "torchparam.envs.engagement.EngagementTask"
    params: str = "continuous"
    grid_points: int = 41
    features: str = "bias"
    alternate: List[Any] = field(
        default_factory=lambda: [{"action": "a2", "param": -50.0}, {"action": "a6", "param": 50.0}]
    )
    schedule: Optional[List[Any]] = None


@dataclass
class GymEnvConfig:
    """``env=gym``: any Gymnasium env with a parameterized action space (see :class:`torchparam.envs.gym_adapter.GymAdapter`)."""

    _target_: str = "torchparam.envs.gym_adapter.GymAdapter"
    id: str = "torchparam/Platform-v0"
    make_kwargs: Dict[str, Any] = field(default_factory=dict)
    max_episode_steps: Optional[int] = None
    vectorization: str = "sync"
    seed: Optional[int] = None
    rescale: bool = False


@dataclass
class PlatformEnvConfig:
    """``env=platform``: the batched Platform domain (see :func:`torchparam.envs.gym_adapter.platform`)."""

    _target_: str = "torchparam.envs.gym_adapter.platform"
    max_steps: int = 200
    noise: bool = True
    rescale: bool = True


@dataclass
class MultiContextEnvConfig(EngagementDynamicsConfig):
    """``env=multi_context``: S contexts with their own optimal tuples (see :class:`torchparam.envs.multi_context.MultiContextEngagement`)."""

    _target_: str = "torchparam.envs.multi_context.MultiContextEngagement"
    contexts: int = 3
    observation: str = "onehot"
    feature_dim: int = 8
    feature_seed: int = 0
    feature_noise: float = 0.0
    context_mode: str = "cycle"
    context_period: int = 50
    context_prob: float = 0.02
    stagger: bool = True
    alternate: Optional[List[Any]] = None
    schedule_seed: int = 0


@dataclass
class ActorCriticConfig:
    """``agent=actor_critic`` (see :class:`torchparam.agent.ParamActorCritic`)."""

    _target_: str = "torchparam.agent.ParamActorCritic"
    gamma: float = 0.7
    alpha_q: float = 0.6
    alpha_critic: float = 0.6
    alpha_actor: float = 0.6
    actor_rule: str = "delta"
    hidden: List[int] = field(default_factory=list)
    activation: str = "tanh"
    init_scale: float = 1.0
    theta_init: Any = 0.0
    grad: str = "auto"
    init: str = "uniform"
    out_init_scale: float = 0.0
    normalize: str = "none"
    theta_bound: str = "none"
    actor_error: str = "td"
    step: str = "plain"


@dataclass
class FixedExplorerConfig:
    """``explorer=fixed`` (see :class:`torchparam.explore.fixed.FixedExplorer`)."""

    _target_: str = "torchparam.explore.fixed.FixedExplorer"
    beta: float = 4.0
    sigma: float = 19.0
    clamp: Optional[float] = 700.0


@dataclass
class MetaExplorerConfig:
    """``explorer=meta`` (see :class:`torchparam.explore.meta.MetaExplorer`)."""

    _target_: str = "torchparam.explore.meta.MetaExplorer"
    reading: str = "integrated"
    tau1: float = 3.0
    tau2: float = 10.0
    mu: float = 0.2
    b0: float = 5.0
    slope: float = 1.0
    g: float = 3.0
    sigma_max: float = 20.0
    sigma_zero: float = 19.8
    long_average: str = "r_bar"
    noise: float = 0.0
    noise_hold: int = 100
    clamp: Optional[float] = 700.0


@dataclass
class MetaStateExplorerConfig:
    """``explorer=meta_state`` (see :class:`torchparam.explore.meta_state.MetaStateExplorer`)."""

    _target_: str = "torchparam.explore.meta_state.MetaStateExplorer"
    states: int = 16
    state_id: str = "auto"
    resolution: float = 1e-3
    sigma_per_action: bool = True
    reading: str = "direct"
    tau1: float = 10.0
    tau2: float = 50.0
    mu: float = 0.2
    b0: float = 5.0
    slope: float = 1.0
    g: float = 100.0
    sigma_max: float = 20.0
    sigma_zero: float = 1.0
    long_average: str = "r_bar"
    clamp: Optional[float] = 700.0


@dataclass
class KalmanExplorerConfig:
    """``explorer=kalman`` (see :class:`torchparam.explore.kalman.KalmanExplorer`); gamma follows the agent's."""

    _target_: str = "torchparam.explore.kalman.KalmanExplorer"
    gamma: float = II("agent.gamma")
    beta: float = 50.0
    phi: float = 7.0
    nu: float = 650.0
    sigma_max: float = 20.0
    sigma_zero: float = 1.0
    eta: float = 0.005
    var_obs: float = 0.07
    kappa: float = 0.01
    noise: str = "multiplicative"
    weights: str = "code"
    init_mean: float = 0.0
    init_cov: float = 1.0
    on_failure: str = "raise"
    states: int = 1
    clamp: Optional[float] = 700.0


@dataclass
class EpsilonExplorerConfig:
    """``explorer=epsilon`` (see :class:`torchparam.explore.epsilon.EpsilonExplorer`)."""

    _target_: str = "torchparam.explore.epsilon.EpsilonExplorer"
    eps_start: float = 1.0
    eps_end: float = 0.1
    anneal_steps: int = 1000
    mode: str = "greedy"
    beta: float = 4.0
    sigma: float = 0.0
    clamp: Optional[float] = 700.0


@dataclass
class SweepConfig:
    """A grid on the run axis: ``+sweep.explorer.sigma=[5,10,19]`` gives each value ``runs`` runs of its own."""

    agent: Dict[str, List[Any]] = field(default_factory=dict)
    explorer: Dict[str, List[Any]] = field(default_factory=dict)


@dataclass
class MetricsConfig:
    """``metrics.*``: what the run keeps of its trajectories (see :class:`torchparam.recorder.Recorder`)."""

    keep: str = "all"
    quantiles: List[float] = field(default_factory=lambda: [0.1, 0.5, 0.9])
    quantiles_of: List[str] = field(default_factory=lambda: ["engagement", "reward", "episode_return"])
    drop: List[str] = field(default_factory=list)
    compress: bool = False


@dataclass
class DashboardConfig:
    """``dashboard.*``: how much of the run TensorBoard gets (see :class:`torchparam.dashboard.Dashboard`)."""

    points: int = 1000


@dataclass
class RunConfig:
    """The top level of ``python -m torchparam.run``."""

    env: Any = MISSING
    agent: Any = MISSING
    explorer: Any = MISSING
    seed: int = 0
    runs: int = 10
    steps: int = 4000
    device: str = "cpu"
    progress: bool = True
    flush_every: int = 1000
    figure: bool = True
    checkpoint: bool = True
    checkpoint_every: int = 0
    resume: Optional[str] = None
    check_finite: bool = True
    threads: int = 1
    compile: int = 0
    flush_denormal: bool = True
    metrics: MetricsConfig = field(default_factory=lambda: MetricsConfig())
    dashboard: DashboardConfig = field(default_factory=lambda: DashboardConfig())
    sweep: SweepConfig = field(default_factory=lambda: SweepConfig())


#: (group, name, schema): each YAML file in ``conf/GROUP/`` extends the schema ``NAME_schema``.
SCHEMAS = [
    ("env", "engagement", EngagementEnvConfig),
    ("env", "gym", GymEnvConfig),
    ("env", "platform", PlatformEnvConfig),
    ("env", "multi_context", MultiContextEnvConfig),
    ("agent", "actor_critic", ActorCriticConfig),
    ("explorer", "fixed", FixedExplorerConfig),
    ("explorer", "meta", MetaExplorerConfig),
    ("explorer", "meta_state", MetaStateExplorerConfig),
    ("explorer", "kalman", KalmanExplorerConfig),
    ("explorer", "epsilon", EpsilonExplorerConfig),
]


def register_configs() -> None:
    """Register every schema in Hydra's ConfigStore (safe to call more than once)."""
    cs = ConfigStore.instance()
    cs.store(name="run_schema", node=RunConfig)
    for group, name, node in SCHEMAS:
        cs.store(group=group, name=f"{name}_schema", node=node)


def build(node: DictConfig, **kwargs: Any) -> Any:
    """Instantiate a config node (the project's one call to Hydra's ``instantiate``).

    Args:
        node: a config node with a ``_target_``.
        **kwargs: run-time arguments the config does not hold (runs, spaces, generators).
    """
    try:
        return instantiate(node, _convert_="all", **kwargs)
    except InstantiationException as e:
        cause = e.__cause__
        if isinstance(cause, ValueError):  # a constructor's own check: pass its message on as is
            raise ConfigError(str(cause)) from cause
        raise


#: the largest run axis and number of steps accepted (one int32 index of every recorded value)
MAX_RUNS_TIMES_STEPS = 2**31 - 1
#: torch.Generator.manual_seed accepts [-2**63, 2**64)
SEED = Number(integer=True, ge=0, lt=2**64)


def check_run_config(cfg: DictConfig) -> None:
    """Semantic checks of the top-level keys, before any work starts.

    Raises:
        ConfigError: naming the key, what was expected and what came.
    """
    integer("threads", cfg.threads, ge=0)
    SEED("seed", cfg.seed)
    for key in ("runs", "steps", "flush_every"):
        integer(key, cfg[key], ge=1)
    if cfg.runs * cfg.steps > MAX_RUNS_TIMES_STEPS:
        raise ConfigError(f"runs x steps must be at most {MAX_RUNS_TIMES_STEPS:,} (one int32 index of every "
                          f"recorded value), got {cfg.runs:,} x {cfg.steps:,}; run fewer runs per process "
                          "(a Hydra multirun of seeds) or fewer steps")
    integer("compile", cfg.compile, ge=0)
    integer("checkpoint_every", cfg.checkpoint_every, ge=0)
    for key in ("flush_every", "checkpoint_every"):
        if cfg.compile and cfg[key] % cfg.compile:
            raise ConfigError(f"compile={cfg.compile} must divide {key}={cfg[key]} (the loop writes at chunk ends)")
    choice("metrics.keep", cfg.metrics.keep, ("all", "mean"))
    for q in cfg.metrics.quantiles:
        number("metrics.quantiles[]", q, ge=0.0, le=1.0)
    integer("dashboard.points", cfg.dashboard.points, ge=0)
    device = str(cfg.device)
    if not (device == "cpu" or device.startswith("cuda")):
        raise ConfigError(f"device must be 'cpu' or 'cuda[:N]', got {device!r}")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"device={device!r} was asked for, but this torch build sees no CUDA device")


def to_container(cfg: DictConfig) -> dict:
    """The resolved config as plain Python (for summaries and logs)."""
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
