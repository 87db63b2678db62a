"""Typed config schemas registered in Hydra's ConfigStore, and the project's one ``instantiate`` helper."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List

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

    reward: str = "paper"  # paper: 0.3 E' + 0.7 (E' - E); code: the authors' 0.3 (E'-5)/5 + 1.4 (E' - E)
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
    switch_period: int = 1000  # the optimal tuple alternates every switch_period steps...


@dataclass
class EngagementEnvConfig(EngagementDynamicsConfig):
    """``env=engagement``: the paper's single-state task (see :class:`torchparam.envs.engagement.EngagementTask`)."""

    _target_: str = "torchparam.envs.engagement.EngagementTask"
    params: str = "continuous"  # or grid (grid_points values in [low, high])
    grid_points: int = 41
    features: str = "bias"  # bias: constant 1 (tabular); tcds: the authors' [0 1 1 0 0]
    alternate: List[Any] = field(  # ...through these tuples (action as a1..a6 or a 0-based index)
        default_factory=lambda: [{"action": "a2", "param": -50.0}, {"action": "a6", "param": 50.0}]
    )
    # or explicit entries [{start: 0, action: a6, param: -20}, ...] (overrides alternate)
    schedule: List[Any] | None = None


@dataclass
class GymEnvConfig:
    """``env=gym``: any Gymnasium env with a parameterized action space.

    See :class:`torchparam.envs.gym_adapter.GymAdapter`.
    """

    _target_: str = "torchparam.envs.gym_adapter.GymAdapter"
    id: str = "torchparam/Platform-v0"  # the registered id (gymnasium.make)
    make_kwargs: Dict[str, Any] = field(default_factory=dict)  # keyword arguments for gymnasium.make
    max_episode_steps: int | None = None  # a time limit to add (null: the registered one)
    vectorization: str = "sync"  # sync (one process) or async (a process per copy)
    seed: int | None = None  # copy i is reset with seed + i; null: drawn from the run's seed
    rescale: bool = False  # expose every parameter on [-1, 1] (mapped affinely to its Box)
    scale_obs: bool = False  # map observation entries with finite bounds onto [-1, 1]


@dataclass
class PlatformEnvConfig:
    """``env=platform``: the batched Platform domain (see :func:`torchparam.envs.gym_adapter.platform`)."""

    _target_: str = "torchparam.envs.gym_adapter.platform"
    max_steps: int = 200  # macro steps before truncation
    noise: bool = True  # the reference's noise; false: deterministic dynamics
    rescale: bool = True  # run, hop and leap parameters all on [-1, 1] (mapped to [0, 30], [0, 720], [0, 430])


@dataclass
class MultiContextEnvConfig(EngagementDynamicsConfig):
    """``env=multi_context``: S contexts with their own optimal tuples; each context's tuple changes every
    ``switch_period`` steps, shifted by ``s * switch_period / S`` for context s when ``stagger``.

    See :class:`torchparam.envs.multi_context.MultiContextEngagement`.
    """

    _target_: str = "torchparam.envs.multi_context.MultiContextEngagement"
    contexts: int = 3  # S
    observation: str = "onehot"  # onehot: [R, S] one-hot; features: a fixed random vector of feature_dim per context
    feature_dim: int = 8
    feature_seed: int = 0
    feature_noise: float = 0.0  # N(0, feature_noise^2) added to the features at every step
    # cycle: context (t // context_period) mod S; random: a change with probability context_prob
    context_mode: str = "cycle"
    context_period: int = 50
    context_prob: float = 0.02
    stagger: bool = True  # ...shifted by s * switch_period / S for context s
    # per context, a list of {action, param} tuples; null: two drawn per context (schedule_seed)
    alternate: List[Any] | None = None
    schedule_seed: int = 0


@dataclass
class ActorCriticConfig:
    """``agent=actor_critic`` (see :class:`torchparam.agent.ParamActorCritic`)."""

    _target_: str = "torchparam.agent.ParamActorCritic"
    gamma: float = 0.7
    alpha_q: float = 0.6
    alpha_critic: float = 0.6
    alpha_actor: float = 0.6
    actor_rule: str = "delta"  # delta: every step, scaled by delta (the paper); cacla: only when delta > 0
    hidden: List[int] = field(default_factory=list)  # [] = linear (tabular) nets; e.g. [64, 64] for an MLP
    activation: str = "tanh"
    init_scale: float = 1.0
    theta_init: Any = 0.0  # a number, or uniform (within the action bounds)
    grad: str = "auto"
    init: str = "uniform"  # uniform, normal, orthogonal
    out_init_scale: float = 0.0  # 0: every net starts at its offset
    normalize: str = "none"  # running: standardise observations with running per-run statistics
    theta_bound: str = "none"  # tanh: squash theta(s) into each action's bounds
    actor_error: str = "td"  # q: scale the actor's step by the executed action's Q-learning error
    step: str = "plain"  # normalized: each step moves the output by alpha * error (stable for MLPs)


@dataclass
class PDQNAgentConfig:
    """``agent=pdqn``: multi-pass P-DQN behind the loop (see :class:`torchparam.deep_agent.PDQNAgent`).

    Defaults are MP-DQN's Platform settings (cycraig/MP-DQN ``run_platform_pdqn.py``).
    """

    _target_: str = "torchparam.deep_agent.PDQNAgent"
    obs_low: List[float] | None = None  # observation bounds mapped to [-1, 1] (or env.scale_obs=true)
    obs_high: List[float] | None = None
    reward_scale: float = 1.0  # factor on rewards before they are learned from (MP-DQN's Goal: 0.02)
    prior: str | None = None  # hand-crafted starting actor (torchparam/learners/priors.py); null: from scratch
    hidden: List[int] = field(default_factory=lambda: [128])  # Q-head hidden layers
    actor_hidden: List[int] = field(default_factory=lambda: [128])  # actor hidden layers
    activation: str = "relu"
    multipass: bool = True  # MP-DQN's K passes (false: P-DQN's single pass)
    gamma: float = 0.9
    batch_size: int = 128
    replay_capacity: int = 10000
    learning_starts: int = 500  # transitions stored before the first update
    updates_per_step: int = 1
    update_every: int = 1  # update on every n-th step only (2 halves the cost of learning)
    n_step: int = 1  # n-step targets
    beta: float = 0.0  # weight of the Monte-Carlo return in the target (MP-DQN's mix)
    lr_q: float = 0.001
    lr_actor: float = 0.0001
    lr_final_factor: float | None = None  # a number f: both rates fall linearly to f x theirs (null: fixed rates)
    lr_decay_start: int = 0  # from this update
    lr_decay_updates: int = 0  # over this many updates (about steps, with update_every 1)
    optimizer: str = "adam"  # adam or sgd
    loss: str = "mse"  # mse or huber
    target_update: str = "polyak"  # polyak (tau_q, tau_actor) or hard (every target_period updates)
    tau_q: float = 0.1
    tau_actor: float = 0.001
    target_period: int = 1000
    clip_grad: float = 10.0  # per-run gradient norm bound (0: none)
    actor_rule: str = "pdqn"  # pdqn: ascend sum_k Q(s, k, x(s)); cacla: toward better executed parameters
    actor_search: int = 0  # M > 0: also toward the best of M uniform draws under Q (Goal's two-peaked shots)
    search_sigma: float | None = None  # null: the draws are uniform in the bounds; a number: x(s) + sigma N(0, 1)
    search_uniform: int = 0  # with search_sigma: the last U of the M draws uniform in the bounds (0: all local)
    search_weight: float = 1.0  # factor on the search's direction beside the gradient's (about 1 / sigma^2: on a par)
    target_noise: float = 0.0  # TD3's target smoothing: x'(s') + clip(noise N(0, 1), +-clip) in the targets (0: none)
    target_noise_clip: float = 0.5
    target_noise_final: float | None = None  # a number: target_noise moves linearly to it (null: constant)
    target_noise_updates: int = 0  # over this many updates (about steps, with update_every 1)
    value_bounds: List[float] | None = None  # [low, high]: bootstrapped values clamped into it (null: none)
    twin_q: bool = False  # a second Q-head; targets and the search take the smaller value (TD3's clipped double Q)
    inverting_gradients: bool = True
    shared: bool = False  # one learner fed by the R environment copies (else R independent learners)
    prioritized: bool = False  # proportional prioritized replay (Schaul et al. 2016) instead of uniform
    priority_alpha: float = 0.6  # its skew (0: uniform)
    priority_beta: float = 0.4  # its importance-sampling exponent


@dataclass
class EpsilonOUExplorerConfig:
    """``explorer=epsilon_ou``: MP-DQN's exploration (see :class:`torchparam.explore.epsilon_ou.EpsilonOUExplorer`)."""

    _target_: str = "torchparam.explore.epsilon_ou.EpsilonOUExplorer"
    epsilon_initial: float = 1.0
    epsilon_final: float = 0.01
    epsilon_episodes: int = 1000  # episodes of the linear schedule, per run
    epsilon_steps: int = 0  # > 0: the schedule runs over this many steps per run instead
    ou_theta: float = 0.15
    ou_sigma: float = 0.0001
    random_params: bool = False  # uniform parameters on random choices


@dataclass
class FixedExplorerConfig:
    """``explorer=fixed`` (see :class:`torchparam.explore.fixed.FixedExplorer`)."""

    _target_: str = "torchparam.explore.fixed.FixedExplorer"
    beta: float = 4.0
    # the Figure 2 baseline, "obtained through parameter optimization"; Figures 1A and 1B set 20 and 10
    sigma: float = 19.0
    clamp: float | None = 700.0


@dataclass
class MetaExplorerConfig:
    """``explorer=meta`` (see :class:`torchparam.explore.meta.MetaExplorer`)."""

    _target_: str = "torchparam.explore.meta.MetaExplorer"
    reading: str = "integrated"  # integrated (the code) or direct (the paper's eq. 6)
    tau1: float = 3.0  # short-term average time constant (steps)
    tau2: float = 10.0  # long-term average time constant (steps)
    mu: float = 0.2  # meta learning rate
    b0: float = 5.0  # F offset: beta at m = 0
    slope: float = 1.0  # F slope
    g: float = 3.0  # G gain
    sigma_max: float = 20.0  # G ceiling
    sigma_zero: float = 19.8  # G(0)
    long_average: str = "r_bar"  # the long average filters r_bar (eq. 5) or r (the code's second variant)
    noise: float = 0.0  # > 0: Schweighofer-Doya perturbation of m, standard deviation (beyond the paper)
    noise_hold: int = 100  # decisions each perturbation is held
    signal: str = "step"  # step (every reward, the paper) or episode (each episode's return; beyond the paper)
    clamp: float | None = 700.0
    # the discrete choice: softmax (the paper's, at beta) or epsilon (MP-DQN's epsilon-greedy; beyond the paper:
    # only sigma is meta-learned then)
    choice: str = "softmax"
    epsilon_initial: float = 1.0  # with choice=epsilon: the schedule's start,
    epsilon_final: float = 0.01  # its end,
    epsilon_episodes: int = 1000  # reached after this many episodes per run (0: epsilon_final throughout)
    random_params: bool = False  # with choice=epsilon: uniform parameters on the random choices


@dataclass
class MetaStateExplorerConfig:
    """``explorer=meta_state`` (see :class:`torchparam.explore.meta_state.MetaStateExplorer`)."""

    _target_: str = "torchparam.explore.meta_state.MetaStateExplorer"
    states: int = 16
    # auto (onehot, else table), onehot, hash (quantised obs hashed mod states), table (learned ids)
    state_id: str = "auto"
    resolution: float = 1e-3  # quantisation step of hash and table
    sigma_per_action: bool = True  # sigma(s, a) from per state-action averages (false: sigma(s))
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
    clamp: float | None = 700.0
    # the discrete choice, as explorer=meta's: softmax at beta(s), or epsilon (MP-DQN's epsilon-greedy, the
    # parameters at sigma(s, a) of the chosen action; beyond the paper)
    choice: str = "softmax"
    epsilon_initial: float = 1.0  # with choice=epsilon: the schedule's start,
    epsilon_final: float = 0.01  # its end,
    epsilon_episodes: int = 1000  # reached after this many episodes per run (0: epsilon_final throughout)
    random_params: bool = False  # with choice=epsilon: uniform parameters on the random choices


@dataclass
class KalmanExplorerConfig:
    """``explorer=kalman`` (see :class:`torchparam.explore.kalman.KalmanExplorer`); gamma follows the agent's."""

    _target_: str = "torchparam.explore.kalman.KalmanExplorer"
    gamma: float = II("agent.gamma")  # the filter's discount follows the agent's
    beta: float = 50.0  # inverse temperature of the bonus softmax (the authors' tcds_kalman value)
    phi: float = 7.0  # weight of the variance bonus (the authors: 7 to 10)
    nu: float = 650.0  # gain of the width sigmoid (the authors' value)
    sigma_max: float = 20.0  # ceiling of the width
    sigma_zero: float = 1.0  # width at P_aa = 0
    eta: float = 0.005  # evolution noise, P += eta P at every decision
    var_obs: float = 0.07  # observation noise variance
    kappa: float = 0.01  # unscented-transform spread
    noise: str = "multiplicative"  # or additive (P += eta I)
    weights: str = "code"  # the authors' sigma-point weights; textbook sums to one
    init_mean: float = 0.0
    init_cov: float = 1.0
    on_failure: str = "raise"  # a covariance that loses positive definiteness: raise, or repair (jitter)
    states: int = 1  # 1: single-state task; S: one-hot observations of length S (S * K values)
    clamp: float | None = 700.0


@dataclass
class EpsilonExplorerConfig:
    """``explorer=epsilon`` (see :class:`torchparam.explore.epsilon.EpsilonExplorer`)."""

    _target_: str = "torchparam.explore.epsilon.EpsilonExplorer"
    eps_start: float = 1.0
    eps_end: float = 0.1
    anneal_steps: int = 1000  # decisions (H&S: 10,000 updates, for far longer runs than the 4000 steps here)
    mode: str = "greedy"  # greedy: argmax Q; softmax: softmax(beta Q)
    beta: float = 4.0  # softmax mode only
    sigma: float = 0.0  # 0: exploit with theta itself; > 0: N(theta, sigma^2)
    clamp: float | None = 700.0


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
    store: str = "auto"


@dataclass
class EvaluateConfig:
    """``evaluate.*``: greedy evaluation on a separate copy of the task.

    See :class:`torchparam.evaluate.GreedyEvaluation`.
    """

    every: int = 0  # steps between learning-curve points (0: none)
    episodes: int = 50  # episodes per run for each curve point
    final_episodes: int = 0  # episodes per run at the end of a finished run (0: none)
    success_return: float | None = None  # an episode whose return reaches this is a success
    max_steps: int = 1_000_000  # a bound on the lockstep steps of one evaluation
    keep_best: bool = False  # keep each learner's best curve-point policy and score it at the end (best_greedy_*)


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
    resume: str | None = None
    check_finite: bool = True
    threads: int = 1
    compile: int = 0
    flush_denormal: bool = True
    metrics: MetricsConfig = field(default_factory=lambda: MetricsConfig())
    dashboard: DashboardConfig = field(default_factory=lambda: DashboardConfig())
    evaluate: EvaluateConfig = field(default_factory=lambda: EvaluateConfig())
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
    ("agent", "pdqn", PDQNAgentConfig),
    ("explorer", "epsilon_ou", EpsilonOUExplorerConfig),
]


#: (group, name, option): YAML files that use option's schema with other values (task-tuned settings);
#: every other group file holds only its schema's defaults.
VARIANTS = [
    ("explorer", "epsilon_ou_uniform", "epsilon_ou"),
    ("explorer", "epsilon_ou_steps", "epsilon_ou"),
    ("explorer", "meta_episode", "meta"),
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


def check_run_config(cfg: DictConfig, combinations: int = 1) -> None:
    """Semantic checks of the top-level keys, before any work starts (``combinations``: of the run-axis
    sweep, each with ``runs`` runs of its own).

    Raises:
        ConfigError: naming the key, what was expected and what came.
    """
    integer("threads", cfg.threads, ge=0)
    SEED("seed", cfg.seed)
    for key in ("runs", "steps", "flush_every"):
        integer(key, cfg[key], ge=1)
    if cfg.runs * combinations * cfg.steps > MAX_RUNS_TIMES_STEPS:
        what, got = (("runs x sweep combinations x steps", f"{cfg.runs:,} x {combinations} x {cfg.steps:,}")
                     if combinations > 1 else ("runs x steps", f"{cfg.runs:,} x {cfg.steps:,}"))
        raise ConfigError(f"{what} must be at most {MAX_RUNS_TIMES_STEPS:,} (one int32 index of every recorded "
                          f"value), got {got}; run fewer runs or sweep values per process (a Hydra multirun) or "
                          "fewer steps")
    integer("compile", cfg.compile, ge=0)
    integer("checkpoint_every", cfg.checkpoint_every, ge=0)
    for key in ("flush_every", "checkpoint_every"):
        if cfg.compile and cfg[key] % cfg.compile:
            raise ConfigError(f"compile={cfg.compile} must divide {key}={cfg[key]} (the loop writes at chunk ends)")
    choice("metrics.keep", cfg.metrics.keep, ("all", "mean"))
    for i, q in enumerate(cfg.metrics.quantiles):
        number(f"metrics.quantiles[{i}]", q, ge=0.0, le=1.0)
    integer("dashboard.points", cfg.dashboard.points, ge=0)
    device = str(cfg.device)
    if not (device == "cpu" or device.startswith("cuda")):
        raise ConfigError(f"device must be 'cpu' or 'cuda[:N]', got {device!r}")
    if device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(f"device={device!r} was asked for, but this torch build sees no CUDA device")
        index = device.partition(":")[2]
        count = torch.cuda.device_count()
        if index and not (index.isdigit() and int(index) < count):
            raise ConfigError(f"device must be 'cuda' or 'cuda:N' with N below the {count} CUDA device(s) "
                              f"this machine has, got {device!r}")


def to_container(cfg: DictConfig) -> dict:
    """The resolved config as plain Python (for summaries and logs)."""
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
