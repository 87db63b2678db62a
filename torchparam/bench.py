"""``python -m torchparam.bench``: agent-steps per second and peak memory over the run axis.

Every row (explorer x runs) runs in a fresh process, so its peak resident memory is its own: the
engagement task with full metrics (or ``--metrics mean``), the step loop timed in ``--rounds``
consecutive segments after a short warm-up (start-up excluded), the median segment reported. The
``reference`` row is the same task written plainly, as a user would without this library: one run,
ordinary ``nn.Module`` heads, ``torch.autograd.grad`` every step. Each one-run library row also
measures the reference again in its own process, interleaved with its segments, and reports the
ratio of the two: on a shared machine, only such side-by-side ratios are comparable.

The ``e2e`` row runs the whole CLI in a fresh process, ``python -m torchparam.run experiment=tcds_meta
runs=1000`` (start-up, config, recording, ``metrics.npz``, TensorBoard, figure and checkpoint
included), and records its wall time, agent-steps per second, the child's peak memory and the bytes
it wrote; beside it, the step loop of the same preset at the same R (a library row), and the ratio
of the two rates: what the artifacts and start-up cost on top of stepping. It ends the full default
table (about 40 s at R = 1000; ``--no-e2e`` leaves it out) and is left out of ``--quick``, ``--runs``,
``--explorers``, ``--side-by-side``, ``--deep`` and ``--envs`` tables; ``--e2e`` measures only it and its
step-loop row.

    python -m torchparam.bench --json bench.json                 # the full table (several minutes)
    python -m torchparam.bench --quick                           # runs 1, 100, 1000; fewer steps
    python -m torchparam.bench --side-by-side --explorers fixed  # reference vs library at R=1 only
    python -m torchparam.bench --compile 20 --runs 1,10,100      # compiled steps (the config's compile=20)
    python -m torchparam.bench --metrics mean --runs 10000       # the reduced-metrics mode
    python -m torchparam.bench --e2e                             # the CLI end to end: tcds_meta, R = 1000
    python -m torchparam.bench --e2e --preset fig1d --e2e-runs 100 --e2e-steps 2000
    python -m torchparam.bench --deep                            # ms per minibatch update of the deep presets
    python -m torchparam.bench --envs                            # the simulators alone, random actions
    python -m torchparam.bench --envs --tasks platform --device cuda   # the native Platform only, on a GPU

The ``--envs`` rows time the environments without an agent: ``env-platform`` is the native
``BatchedPlatform`` (R copies on the run axis, on ``--device``), ``env-goal`` is R ``GoalEnv`` copies
with ``experiment=bench_goal``'s observation (scaled, MP-DQN's three extra features) stepped one after
the other, as ``SyncVectorEnv`` steps them there (CPU, plain Python). Actions are uniform in the
bounds, seeded; agent-steps/s counts run-steps (R per lockstep step), and each record has the sub-steps
simulated per second.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

EXPLORERS = ("fixed", "meta", "kalman")
RUNS = (1, 10, 100, 1000, 10000)
QUICK_RUNS = (1, 100, 1000)
WARMUP = 10
E2E_PRESET, E2E_RUNS = "tcds_meta", 1000


def default_steps(quick: bool) -> int:
    """Steps per library row: 1000 (the targets' R = 10,000 x 1000 steps), 200 with ``--quick``."""
    return 200 if quick else 1000


def peak_rss_mb() -> float:
    """Peak resident memory of this process (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def machine() -> dict:
    """What ran the benchmark: CPU, cores, torch, and the load average (other users' work counts too)."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "python": platform.python_version(),
            "load_avg_1min": round(os.getloadavg()[0], 2)}


def _build_experiment():
    """``torchparam.app.build_experiment``, imported when a row is built (the bench's parent process never needs it)."""
    from torchparam.app import build_experiment

    return build_experiment


def build(explorer: str | None, runs: int, steps: int, device: str, metrics: str, threads: int, compile: int = 0,
          preset: str | None = None):
    """A composed experiment, as ``python -m torchparam.run`` builds it: the engagement task, or ``preset``.

    Args:
        explorer: the ``explorer=`` choice; ``None`` keeps the preset's.
        preset: an ``experiment=`` preset (``tcds_meta``); ``None``: the default config.
    """
    from hydra import compose

    import torchparam.run as run_app  # registers the schemas and resolvers

    build_experiment = _build_experiment()
    conf = run_app.config_path()
    overrides = [f"experiment={preset}"] if preset else []
    overrides += [f"explorer={explorer}"] if explorer else []
    overrides += [f"runs={runs}", f"steps={steps}", f"device={device}", f"metrics.keep={metrics}",
                  f"threads={threads}", f"compile={compile}"]
    with _hydra(conf):
        run_app.check_experiment(preset)
        cfg = compose("config", overrides=overrides)
    return build_experiment(cfg)


def _hydra(conf: str):
    """Hydra initialised on the app's configs (a checkout's ``conf/`` or the package's)."""
    from hydra import initialize_config_dir, initialize_config_module

    if conf.startswith("pkg://"):
        return initialize_config_module(config_module=conf[len("pkg://"):], version_base="1.3")
    return initialize_config_dir(config_dir=conf, version_base="1.3")


def check_preset(preset: str) -> None:
    """A :class:`~torchparam.errors.ConfigError` unless ``preset`` names a recipe in conf/experiment/."""
    import torchparam.run as run_app

    with _hydra(run_app.config_path()):
        run_app.check_experiment(preset)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        import torch

        torch.cuda.synchronize()


def measure_library(explorer: str | None, runs: int, steps: int, device: str, metrics: str = "all", threads: int = 1,
                    rounds: int = 5, side_by_side: bool = False, compile: int = 0, preset: str | None = None) -> dict:
    """Time the step loop of one experiment in ``rounds`` segments (the reference between them if asked).

    The warm-up (first-call overheads, buffer allocation, and with ``compile`` the compilation) is
    not timed; its wall time is reported as ``warmup_s``.
    """
    warmup = 2 * compile if compile else WARMUP
    exp = build(explorer, runs, steps + warmup + compile, device, metrics, threads, compile, preset)
    start = time.perf_counter()
    while exp.t < warmup:
        exp.step()
    _sync(device)
    warmup_s = time.perf_counter() - start
    bounds = [warmup + round(i * steps / rounds) for i in range(rounds + 1)]
    rates, reference, wall, done = [], [], 0.0, 0
    for b in bounds[1:]:
        if side_by_side:
            reference.append(measure_reference(max(steps // rounds, 100), device)["agent_steps_per_s"])
        start, a = time.perf_counter(), exp.t
        while exp.t < b:
            exp.step()
        _sync(device)
        seconds = time.perf_counter() - start
        wall, done = wall + seconds, done + exp.t - a
        rates.append(runs * (exp.t - a) / seconds)
    exp.recorder.flush()
    rec = {"agent_steps_per_s": statistics.median(rates), "agent_steps_per_s_rounds": rates, "wall_s": wall,
           "steps_timed": done, "warmup_s": round(warmup_s, 2)}
    if side_by_side:
        rec["reference_agent_steps_per_s"] = statistics.median(reference)
        rec["speedup_vs_reference"] = statistics.median(lib / ref for lib, ref in zip(rates, reference))
    return rec


def dir_bytes(path: Path) -> int:
    """Bytes of all files under ``path``."""
    return sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file())


def measure_e2e(preset: str = E2E_PRESET, runs: int = E2E_RUNS, steps: int | None = None, device: str = "cpu",
                metrics: str = "all", threads: int = 1, compile: int = 0) -> dict:
    """Run ``python -m torchparam.run experiment=<preset>`` in a child process and measure it whole.

    Call it in a process that has started no other child: the peak memory is ``RUSAGE_CHILDREN``'s,
    the largest child this process waited for.

    Args:
        steps: ``None`` keeps the preset's.

    Returns:
        Wall time, agent-steps/s (runs x steps / wall), the child's peak RSS and CPU time, the bytes of
        the run directory and of ``metrics.npz``, and their ratio.

    Raises:
        RuntimeError: the CLI failed (its last stderr line is in the message).
    """
    from omegaconf import OmegaConf

    with tempfile.TemporaryDirectory(prefix="torchparam-e2e-") as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "torchparam.run", f"experiment={preset}", f"runs={runs}", f"device={device}",
               f"metrics.keep={metrics}", f"threads={threads}", f"compile={compile}", f"hydra.run.dir={out}"]
        cmd += [f"steps={steps}"] if steps is not None else []
        start = time.perf_counter()
        res = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if res.returncode != 0:
            last = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"exit status {res.returncode}"
            raise RuntimeError(f"python -m torchparam.run experiment={preset} runs={runs} failed: {last}")
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        steps = int(OmegaConf.load(out / ".hydra" / "config.yaml").steps)
        written, npz = dir_bytes(out), (out / "metrics.npz").stat().st_size
    return {"preset": preset, "runs": runs, "steps": steps, "wall_s": round(wall, 2),
            "agent_steps_per_s": runs * steps / wall, "peak_rss_mb": round(usage.ru_maxrss / 1024.0, 1),
            "child_cpu_s": round(usage.ru_utime + usage.ru_stime, 2), "bytes_written": written,
            "metrics_npz_bytes": npz, "bytes_written_per_metrics_npz": round(written / npz, 3)}


def measure_reference(steps: int, device: str = "cpu", seed: int = 0) -> dict:
    """The same task written plainly: one run, ``nn.Linear`` heads, ``autograd.grad`` every step.

    Paper reward, the library's default hyper-parameters (gamma 0.7, learning rates 0.6, beta 4,
    sigma 20), engagement kept as a Python list; the environment in Python floats, as one would
    write it for one run.
    """
    import torch
    from torch import nn

    dev = torch.device(device)
    g = torch.Generator(device=dev).manual_seed(seed)
    q_head, actor, critic = (nn.Linear(1, k, bias=False).to(dev) for k in (6, 6, 1))
    for net in (q_head, actor, critic):
        nn.init.zeros_(net.weight)
    obs = torch.ones(1, device=dev)
    beta, sigma, gamma, a_q, a_c, a_a = 4.0, 20.0, 0.7, 0.6, 0.6, 0.6
    e, engagement = 5.0, []
    _sync(device)
    start = time.perf_counter()
    for t in range(steps):
        a_star, mu_star = (1, -50.0) if (t // 1000) % 2 == 0 else (5, 50.0)
        q = q_head(obs)
        probs = torch.softmax(beta * q.detach(), 0)
        a = int(torch.multinomial(probs, 1, generator=g))
        theta = actor(obs)
        x = float((theta[a].detach() + sigma * torch.randn((), generator=g, device=dev)).clamp(-100, 100))
        h = 2 * (math.exp(-(x - mu_star) ** 2 / 200.0) - 0.5)
        e_new = (e + 0.1 * (10 - e) * h if h >= 0 else e + 0.05 * e * h) if a == a_star else e - 0.05 * e
        r = 0.3 * e_new + 0.7 * (e_new - e)
        e = e_new
        engagement.append(e)
        v = critic(obs)[0]
        delta = r + gamma * v.detach() - v.detach()
        q_err = r + gamma * q.detach().max() - q[a].detach()
        params = [q_head.weight, critic.weight, actor.weight]
        grads = torch.autograd.grad([q[a], v, theta[a]], params)
        with torch.no_grad():
            q_head.weight += a_q * q_err * grads[0]
            critic.weight += a_c * delta * grads[1]
            actor.weight += a_a * delta * (x - theta[a].detach()) * grads[2]
    _sync(device)
    wall = time.perf_counter() - start
    return {"agent_steps_per_s": steps / wall, "wall_s": wall}


#: the deep rows: the learners of ``experiment=bench_goal`` and ``experiment=bench_platform``
DEEP_TASKS = ("goal", "platform")


def measure_deep(task: str, runs: int, updates: int, device: str = "cpu", seed: int = 0) -> dict:
    """Milliseconds per minibatch update of the learner of ``experiment=bench_<task>``, R runs on the run axis.

    The learner is the preset's as the app builds it (its sizes, actor search, target smoothing and
    replay, prioritized on Goal), so the row times what a preset training updates. Its replay holds
    500 random transitions; 20 updates warm up, then ``updates`` are timed. As in the app, freed
    memory stays in the heap (:mod:`torchparam.allocator`).
    """
    import torch

    from torchparam.allocator import keep_freed_memory
    from torchparam.learners import Experience

    keep_freed_memory()
    learner = build(None, runs, updates, device, "mean", torch.get_num_threads(), preset=f"bench_{task}").agent.learner
    gen = torch.Generator().manual_seed(seed)
    s, k, p = learner.obs_dim, learner.space.num_actions, learner.space.num_params
    no = torch.zeros(runs, dtype=torch.bool, device=device)

    def rand(*shape: int):
        return torch.rand(*shape, generator=gen).to(device)

    for _ in range(500):
        learner.observe(Experience(rand(runs, s), torch.randint(0, k, (runs,), generator=gen).to(device),
                                   rand(runs, p) * 2 - 1, rand(runs), rand(runs, s), no, no))
    draws = torch.Generator(device=device).manual_seed(seed)
    for _ in range(20):
        learner.update(draws)
    _sync(device)
    start = time.perf_counter()
    for _ in range(updates):
        learner.update(draws)
    _sync(device)
    wall = time.perf_counter() - start
    return {"ms_per_update": 1e3 * wall / updates, "agent_steps_per_s": runs * updates / wall, "wall_s": wall}


#: the simulator rows (``--envs``)
ENV_TASKS = ("platform", "goal")


def measure_env(task: str, runs: int, steps: int, device: str = "cpu", seed: int = 0) -> dict:
    """Macro steps per second of a simulator alone under uniformly random actions, R copies.

    Five steps warm up, then ``steps`` lockstep steps are timed. ``substeps_per_s`` counts the sub-steps
    simulated, over all copies (on the run axis, the lockstep loop runs as long as the longest copy's).
    """
    if task == "platform":
        import torch

        from torchparam.envs.platform import BatchedPlatform
        from torchparam.spaces import ParamAction

        env = BatchedPlatform(runs, device=device)
        gen = torch.Generator(device=device).manual_seed(seed)
        env.reset(gen)

        def act() -> int:
            kind = torch.randint(0, 3, (runs,), generator=gen, device=device)
            low, high = env.space.bounds_of(kind)
            result = env.step(ParamAction(kind, low + (high - low) * torch.rand(runs, 1, generator=gen, device=device)),
                              gen)
            return int(result.info["substeps"].sum())
    elif task == "goal":
        from torchparam.envs.goal import GoalEnv

        envs = [GoalEnv(scale=True, extra_features=True) for _ in range(runs)]
        for r, e in enumerate(envs):
            e.reset(seed=seed + r)
            e.action_space.seed(seed + r)

        def act() -> int:
            done = 0
            for e in envs:
                _, _, terminated, truncated, info = e.step(e.action_space.sample())
                done += info["substeps"]
                if terminated or truncated:
                    e.reset()
            return done
    else:
        raise ValueError(f"measure_env: task must be one of {ENV_TASKS}, got {task!r}")
    for _ in range(5):
        act()
    _sync(device)
    start, substeps = time.perf_counter(), 0
    for _ in range(steps):
        substeps += act()
    _sync(device)
    wall = time.perf_counter() - start
    return {"agent_steps_per_s": runs * steps / wall, "steps_per_s": steps / wall, "substeps_per_s": substeps / wall,
            "wall_s": wall}


def one(args: argparse.Namespace) -> dict:
    """Measure one row in this process; its JSON record."""
    import torch

    torch.set_num_threads(args.threads)
    if args.explorer.startswith("env-"):
        device = args.device if args.explorer == "env-platform" else "cpu"
        rec = measure_env(args.explorer[4:], args.runs, args.steps, device)
        return {"explorer": args.explorer, "runs": args.runs, "steps": args.steps, "device": device,
                "peak_rss_mb": round(peak_rss_mb(), 1), "threads": args.threads, **rec, **machine()}
    if args.explorer.startswith("deep-"):
        rec = measure_deep(args.explorer[5:], args.runs, args.steps, args.device)
        return {"explorer": args.explorer, "runs": args.runs, "steps": args.steps, "device": args.device,
                "peak_rss_mb": round(peak_rss_mb(), 1), "threads": args.threads, **rec, **machine()}
    if args.explorer == "e2e":
        rec = measure_e2e(args.preset, args.runs, args.e2e_steps, args.device, args.metrics, args.threads,
                          args.compile)
        return {"explorer": "e2e", "device": args.device, "metrics": args.metrics, "threads": args.threads,
                "compile": args.compile, **rec, **machine()}
    if args.explorer == "preset":  # the step loop of the e2e row's preset
        rec = measure_library(None, args.runs, args.steps, args.device, args.metrics, args.threads, args.rounds,
                              compile=args.compile, preset=args.preset)
        return {"explorer": "preset", "preset": args.preset, "runs": args.runs, "steps": args.steps,
                "device": args.device, "agent_steps_per_s": rec.pop("agent_steps_per_s"),
                "peak_rss_mb": round(peak_rss_mb(), 1), "metrics": args.metrics, "threads": args.threads,
                "compile": args.compile, **rec, **machine()}
    if args.explorer == "reference":
        rates = [measure_reference(max(args.steps // args.rounds, 100), args.device)["agent_steps_per_s"]
                 for _ in range(args.rounds)]
        rec = {"agent_steps_per_s": statistics.median(rates), "agent_steps_per_s_rounds": rates}
    else:
        rec = measure_library(args.explorer, args.runs, args.steps, args.device, args.metrics, args.threads,
                              args.rounds, side_by_side=args.side_by_side, compile=args.compile)
    return {"explorer": args.explorer, "runs": args.runs, "steps": args.steps, "device": args.device,
            "agent_steps_per_s": rec.pop("agent_steps_per_s"), "peak_rss_mb": round(peak_rss_mb(), 1),
            "metrics": args.metrics, "threads": args.threads, "compile": 0 if args.explorer == "reference" else
            args.compile, **rec, **machine()}


def row_line(rec: dict) -> str:
    ratio = f"{rec['speedup_vs_reference']:.2f}x ref" if "speedup_vs_reference" in rec else ""
    if rec["explorer"] == "e2e":
        ratio = (f"{rec['preset']}, {rec['wall_s']:.1f} s, {rec['bytes_written'] / 1e6:,.1f} MB written "
                 f"({rec['bytes_written_per_metrics_npz']:.2f}x metrics.npz)")
        if "e2e_vs_step_loop" in rec:
            ratio += f", {rec['e2e_vs_step_loop']:.2f}x step loop"
    elif rec["explorer"] == "preset":
        ratio = f"{rec['preset']} step loop"
    elif rec["explorer"].startswith("deep-"):
        ratio = f"{rec['ms_per_update']:.2f} ms per update (agent-steps/s: one update per step)"
    elif rec["explorer"].startswith("env-"):
        ratio = (f"{rec['steps_per_s']:,.1f} lockstep steps/s, {rec['substeps_per_s']:,.0f} sub-steps/s "
                 f"({rec['device']})")
    return (f"{rec['explorer']:>13} {rec['runs']:>6} {rec['steps']:>6} {rec['agent_steps_per_s']:>15,.0f} "
            f"{rec['peak_rss_mb']:>12,.0f} {rec['load_avg_1min']:>6.2f}  {ratio}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torchparam.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, help="write the records to this file")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--quick", action="store_true", help=f"runs {QUICK_RUNS} and fewer steps")
    parser.add_argument("--explorers", default=",".join(EXPLORERS), help="comma-separated explorers")
    parser.add_argument("--runs", default=None, help=f"comma-separated run counts (default {RUNS})")
    parser.add_argument("--steps", type=int, default=None,
                        help="steps per library row (default 1000; quick 200), updates per --deep row (300), "
                             "macro steps per --envs row (200)")
    parser.add_argument("--rounds", type=int, default=5, help="timed segments per row; the median is reported")
    parser.add_argument("--metrics", default="all", choices=("all", "mean"), help="metrics.keep of the runs")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (the config's `threads`)")
    parser.add_argument("--compile", type=int, default=0,
                        help="steps per compiled call (the config's `compile`; 0: eager); must divide 1000")
    parser.add_argument("--side-by-side", action="store_true",
                        help="only the reference and the one-run library rows, interleaved in one process each")
    parser.add_argument("--no-reference", action="store_true", help="skip the reference row")
    parser.add_argument("--e2e", action="store_true",
                        help="only the end-to-end CLI row and the step-loop row of its preset at the same runs")
    parser.add_argument("--no-e2e", action="store_true", help="leave the end-to-end row out of the default table")
    parser.add_argument("--preset", default=E2E_PRESET, help=f"experiment= preset of the e2e row ({E2E_PRESET})")
    parser.add_argument("--e2e-runs", type=int, default=E2E_RUNS, help=f"runs of the e2e row (default {E2E_RUNS})")
    parser.add_argument("--e2e-steps", type=int, default=None, help="steps of the e2e row (default: the preset's)")
    parser.add_argument("--deep", action="store_true",
                        help="only the deep rows: ms per P-DQN minibatch update on Goal's and Platform's sizes "
                             "(--steps updates, --runs run counts, default 1,3,10)")
    parser.add_argument("--envs", action="store_true",
                        help="only the simulator rows: the native Platform and Goal under random actions "
                             "(--steps macro steps, default 200; --runs run counts, default 1,10,100)")
    parser.add_argument("--tasks", default=None,
                        help="comma-separated tasks of the --deep or --envs rows (default: all; "
                             f"--deep: {','.join(DEEP_TASKS)}, --envs: {','.join(ENV_TASKS)})")
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--explorer", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.deep and args.envs:
        parser.error("--deep and --envs are separate tables: give one of them")
    known = DEEP_TASKS if args.deep else ENV_TASKS
    if args.tasks is not None and not args.one:
        if not (args.deep or args.envs):
            parser.error("--tasks picks rows of --deep or --envs: give one of them")
        tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
        unknown = [t for t in tasks if t not in known]
        if unknown or not tasks:
            parser.error(f"--tasks: expected some of {','.join(known)}, got {args.tasks!r}")
    else:
        tasks = list(known)
    args.steps = args.steps or (300 if args.deep else 200 if args.envs else default_steps(args.quick))
    if args.one:
        args.runs = int(args.runs)
        print(json.dumps(one(args)))
        return 0
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            print(f"torchparam bench: --device {args.device} was asked for, but this torch build sees no CUDA device",
                  file=sys.stderr)
            return 2
    if args.e2e:
        from torchparam.errors import ConfigError

        try:
            check_preset(args.preset)
        except ConfigError as error:
            print(f"torchparam bench: --preset: {error}", file=sys.stderr)
            return 2
    runs = [1] if args.side_by_side else [int(r) for r in args.runs.split(",")] if args.runs else \
        list(QUICK_RUNS if args.quick else RUNS)
    only = args.e2e or args.deep or args.envs
    rows = [] if args.no_reference or only else [("reference", 1)]
    rows += [] if only else [(ex, r) for ex in args.explorers.split(",") for r in runs]
    if args.deep:
        deep_runs = [int(r) for r in args.runs.split(",")] if args.runs else [1, 3, 10]
        rows += [(f"deep-{task}", r) for task in tasks for r in deep_runs]
    if args.envs:
        env_runs = [int(r) for r in args.runs.split(",")] if args.runs else [1, 10, 100]
        rows += [(f"env-{task}", r) for task in tasks for r in env_runs]
    default_table = not (only or args.quick or args.side_by_side or args.runs
                         or args.explorers != ",".join(EXPLORERS))
    if args.e2e or (default_table and not args.no_e2e):
        rows += [("preset", args.e2e_runs), ("e2e", args.e2e_runs)]  # the step loop first: the e2e row's ratio
    info = machine()
    print(f"torchparam bench: {info['cpu']}, {info['cores']} cores, torch {info['torch']}, python {info['python']}, "
          f"device {args.device}, metrics {args.metrics}, threads {args.threads}, compile {args.compile}, "
          f"library rows: median of {args.rounds} rounds")
    print(f"{'explorer':>13} {'runs':>6} {'steps':>6} {'agent-steps/s':>15} {'peak RSS MB':>12} {'load':>6}")
    records: list[dict[str, Any]] = []
    if args.json:  # the table is written now and after every row, whole or not at all: a table stopped
        _write_records(args.json, records)  # part-way keeps the rows it measured
    failed = 0
    for explorer, r in rows:
        # a fresh process per row: peak memory is per configuration, and rows share no caches
        cmd = [sys.executable, "-m", "torchparam.bench", "--one", "--explorer", explorer, "--runs", str(r),
               "--steps", str(args.steps), "--device", args.device, "--metrics", args.metrics,
               "--threads", str(args.threads), "--rounds", str(args.rounds), "--compile", str(args.compile)]
        if r == 1 and explorer not in ("reference", "e2e", "preset") and not explorer.startswith(("deep-", "env-")):
            cmd.append("--side-by-side")
        if explorer in ("e2e", "preset"):
            cmd += ["--preset", args.preset] + (["--e2e-steps", str(args.e2e_steps)] if args.e2e_steps else [])
        env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
        res = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if res.returncode != 0:
            failed += 1
            last = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"exit status {res.returncode}"
            print(f"{explorer:>13} {r:>6} failed: {last}")
            continue
        rec = json.loads(res.stdout.strip().splitlines()[-1])
        loop = next((x for x in records if x["explorer"] == "preset" and x["runs"] == r), None)
        if explorer == "e2e" and loop is not None:
            rec["step_loop_agent_steps_per_s"] = loop["agent_steps_per_s"]
            rec["e2e_vs_step_loop"] = rec["agent_steps_per_s"] / loop["agent_steps_per_s"]
        records.append(rec)
        print(row_line(rec), flush=True)
        if args.json:
            _write_records(args.json, records)
    return 1 if failed else 0


def _write_records(path: Path, records: list[dict[str, Any]]) -> None:
    from torchparam.atomic import write_atomically

    data = json.dumps(records, indent=1).encode()
    write_atomically(path, lambda f: f.write(data), sync=False)


if __name__ == "__main__":
    sys.exit(main())
