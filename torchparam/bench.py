"""``python -m torchparam.bench``: agent-steps per second and peak memory over the run axis.

Every row (explorer x runs) runs in a fresh process, so its peak resident memory is its own: the
engagement task with full metrics (or ``--metrics mean``), the step loop timed in ``--rounds``
consecutive segments after a short warm-up (start-up excluded), the median segment reported. The
``reference`` row is the same task written plainly, as a user would without this library: one run,
ordinary ``nn.Module`` heads, ``torch.autograd.grad`` every step. Each one-run library row also
measures the reference again in its own process, interleaved with its segments, and reports the
ratio of the two: on a shared machine, only such side-by-side ratios are comparable.

    python -m torchparam.bench --json bench.json                 # the full table (several minutes)
    python -m torchparam.bench --quick                           # runs 1, 100, 1000; fewer steps
    python -m torchparam.bench --side-by-side --explorers fixed  # reference vs library at R=1 only
    python -m torchparam.bench --compile 20 --runs 1,10,100      # compiled steps (the config's compile=20)
    python -m torchparam.bench --metrics mean --runs 10000       # the reduced-metrics mode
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
import time
from pathlib import Path

EXPLORERS = ("fixed", "meta", "kalman")
RUNS = (1, 10, 100, 1000, 10000)
QUICK_RUNS = (1, 100, 1000)
WARMUP = 10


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


def build(explorer: str, runs: int, steps: int, device: str, metrics: str, threads: int, compile: int = 0):
    """A composed experiment of the engagement task, as ``python -m torchparam.run`` builds it."""
    from hydra import compose, initialize_config_dir, initialize_config_module

    import torchparam.run as run_app  # registers the schemas and resolvers
    from torchparam.loop import build_experiment

    conf = run_app.config_path()
    overrides = [f"explorer={explorer}", f"runs={runs}", f"steps={steps}", f"device={device}",
                 f"metrics.keep={metrics}", f"threads={threads}", f"compile={compile}"]
    if conf.startswith("pkg://"):
        ctx = initialize_config_module(config_module=conf[len("pkg://"):], version_base="1.3")
    else:
        ctx = initialize_config_dir(config_dir=conf, version_base="1.3")
    with ctx:
        cfg = compose("config", overrides=overrides)
    return build_experiment(cfg)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        import torch

        torch.cuda.synchronize()


def measure_library(explorer: str, runs: int, steps: int, device: str, metrics: str = "all", threads: int = 1,
                    rounds: int = 5, side_by_side: bool = False, compile: int = 0) -> dict:
    """Time the step loop of one experiment in ``rounds`` segments (the reference between them if asked).

    The warm-up (first-call overheads, buffer allocation, and with ``compile`` the compilation) is
    not timed; its wall time is reported as ``warmup_s``.
    """
    warmup = 2 * compile if compile else WARMUP
    exp = build(explorer, runs, steps + warmup + compile, device, metrics, threads, compile)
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


def one(args: argparse.Namespace) -> dict:
    """Measure one row in this process; its JSON record."""
    import torch

    torch.set_num_threads(args.threads)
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
    return (f"{rec['explorer']:>10} {rec['runs']:>6} {rec['steps']:>6} {rec['agent_steps_per_s']:>15,.0f} "
            f"{rec['peak_rss_mb']:>12,.0f} {rec['load_avg_1min']:>6.2f}  {ratio}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m torchparam.bench", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, help="write the records to this file")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--quick", action="store_true", help=f"runs {QUICK_RUNS} and fewer steps")
    parser.add_argument("--explorers", default=",".join(EXPLORERS), help="comma-separated explorers")
    parser.add_argument("--runs", default=None, help=f"comma-separated run counts (default {RUNS})")
    parser.add_argument("--steps", type=int, default=None, help="steps per library row (default 1000; quick 200)")
    parser.add_argument("--rounds", type=int, default=5, help="timed segments per row; the median is reported")
    parser.add_argument("--metrics", default="all", choices=("all", "mean"), help="metrics.keep of the runs")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (the config's `threads`)")
    parser.add_argument("--compile", type=int, default=0,
                        help="steps per compiled call (the config's `compile`; 0: eager); must divide 1000")
    parser.add_argument("--side-by-side", action="store_true",
                        help="only the reference and the one-run library rows, interleaved in one process each")
    parser.add_argument("--no-reference", action="store_true", help="skip the reference row")
    parser.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--explorer", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    args.steps = args.steps or default_steps(args.quick)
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
    runs = [1] if args.side_by_side else [int(r) for r in args.runs.split(",")] if args.runs else \
        list(QUICK_RUNS if args.quick else RUNS)
    rows = [] if args.no_reference else [("reference", 1)]
    rows += [(ex, r) for ex in args.explorers.split(",") for r in runs]
    info = machine()
    print(f"torchparam bench: {info['cpu']}, {info['cores']} cores, torch {info['torch']}, python {info['python']}, "
          f"device {args.device}, metrics {args.metrics}, threads {args.threads}, compile {args.compile}, "
          f"median of {args.rounds} rounds")
    print(f"{'explorer':>10} {'runs':>6} {'steps':>6} {'agent-steps/s':>15} {'peak RSS MB':>12} {'load':>6}")
    records, failed = [], 0
    for explorer, r in rows:
        # a fresh process per row: peak memory is per configuration, and rows share no caches
        cmd = [sys.executable, "-m", "torchparam.bench", "--one", "--explorer", explorer, "--runs", str(r),
               "--steps", str(args.steps), "--device", args.device, "--metrics", args.metrics,
               "--threads", str(args.threads), "--rounds", str(args.rounds), "--compile", str(args.compile)]
        if r == 1 and explorer != "reference":
            cmd.append("--side-by-side")
        env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
        res = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if res.returncode != 0:
            failed += 1
            last = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else f"exit status {res.returncode}"
            print(f"{explorer:>10} {r:>6} failed: {last}")
            continue
        rec = json.loads(res.stdout.strip().splitlines()[-1])
        records.append(rec)
        print(row_line(rec), flush=True)
    if args.json:
        args.json.write_text(json.dumps(records, indent=1))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
