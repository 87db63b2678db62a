"""The GPU path of the multi-state half: the native Platform, the deep learner and both presets on ``cuda``.

Every test here needs a CUDA device and is skipped without one (the CPU suite has its own tests of each
part); ``.ci/gpu`` runs this file there. Where CPU and CUDA can be given the same inputs, their numbers are
held together within floating-point reordering; the random draws of the two devices' generators differ,
so runs with draws are held to what must hold whatever the draws (finite, within bounds, the fields).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchparam.envs.platform import BatchedPlatform
from torchparam.learners import Experience, PDQNLearner
from torchparam.learners.replay import Batch
from torchparam.spaces import ParamAction, ParamActionSpace

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")

ROOT = Path(__file__).resolve().parent.parent


def _platform_actions(runs: int, steps: int, seed: int) -> list[ParamAction]:
    """Seeded uniform macro-actions, drawn on the CPU so both devices get the same ones."""
    env, g = BatchedPlatform(runs), torch.Generator().manual_seed(seed)
    out = []
    for _ in range(steps):
        kind = torch.randint(0, 3, (runs,), generator=g)
        low, high = env.space.bounds_of(kind)
        out.append(ParamAction(kind, low + (high - low) * torch.rand(runs, 1, generator=g)))
    return out


def test_native_platform_on_cuda_follows_the_cpu_without_noise():
    # the deterministic dynamics (noise=False), float64, the same actions: CUDA runs every sub-step in full
    # (no CPU skips) and may turn a division by DT into a product with its inverse (an ulp apart), so the
    # trajectories agree to rounding and every run ends its actions at the same sub-steps
    runs = 6
    cpu = BatchedPlatform(runs, dtype=torch.float64, noise=False)
    gpu = BatchedPlatform(runs, dtype=torch.float64, noise=False, device="cuda")
    assert not gpu._skips
    assert torch.allclose(cpu.reset(), gpu.reset().cpu())
    ended = 0
    for action in _platform_actions(runs, 60, seed=3):
        a = cpu.step(action)
        b = gpu.step(ParamAction(action.action.cuda(), action.param.cuda()))
        assert torch.equal(a.info["substeps"], b.info["substeps"].cpu())
        assert torch.equal(a.terminated, b.terminated.cpu()) and torch.equal(a.truncated, b.truncated.cpu())
        for x, y in [(a.obs, b.obs), (a.next_obs, b.next_obs), (a.reward, b.reward)]:
            assert torch.allclose(x, y.cpu(), rtol=1e-9, atol=1e-9)
        ended += int(a.terminated.sum())
    assert ended > 0  # the comparison crossed episode ends and resets


def test_native_platform_on_cuda_with_noise_keeps_its_invariants():
    runs = 64
    env, g = BatchedPlatform(runs, device="cuda"), torch.Generator(device="cuda").manual_seed(0)
    obs = env.reset(g)
    assert obs.device.type == "cuda" and obs.shape == (runs, 9)
    returns = []
    for action in _platform_actions(runs, 60, seed=4):
        res = env.step(ParamAction(action.action.cuda(), action.param.cuda()), g)
        assert torch.isfinite(res.obs).all() and torch.isfinite(res.reward).all()
        assert ((res.reward >= 0) & (res.reward <= 1)).all()
        done = res.terminated | res.truncated
        returns += res.info["episode_return"][done].tolist()
    assert returns and all(0.0 <= r <= 1.0 + 1e-6 for r in returns)


def _fed_learners(runs: int = 3, **kw) -> tuple[PDQNLearner, PDQNLearner, Batch]:
    """The same learner on the CPU and on CUDA (one starting weight draw), fed the same transitions,
    and one minibatch of the CPU's replay, for both."""
    space = ParamActionSpace.uniform(3, 2, -1.0, 1.0)
    opts = dict(hidden=(32,), actor_hidden=(32,), batch_size=16, replay_capacity=200, learning_starts=16,
                gamma=0.9, tau_q=0.1, tau_actor=0.01, clip_grad=1.0, **kw)
    cpu = PDQNLearner(runs, 5, space, generator=torch.Generator().manual_seed(0), **opts)
    gpu = PDQNLearner(runs, 5, space, generator=torch.Generator().manual_seed(0), **opts).to("cuda")
    data = torch.Generator().manual_seed(1)
    for _ in range(64):
        obs, nxt = torch.rand(runs, 5, generator=data) * 2 - 1, torch.rand(runs, 5, generator=data) * 2 - 1
        action = torch.randint(0, 3, (runs,), generator=data)
        params = torch.rand(runs, 6, generator=data) * 2 - 1
        reward = torch.rand(runs, generator=data)
        term = torch.rand(runs, generator=data) < 0.2
        t = Experience(obs, action, params, reward, nxt, term, torch.zeros(runs, dtype=torch.bool))
        cpu.observe(t)
        gpu.observe(Experience(*(x.cuda() for x in t)))
    batch = cpu.replay.sample(16, torch.Generator().manual_seed(2))
    return cpu, gpu, batch


def _to_cuda(b: Batch) -> Batch:
    return Batch._make(None if t is None else t.cuda() for t in b)


def test_deep_learner_on_cuda_computes_the_cpus_values_targets_and_ascent():
    cpu, gpu, b = _fed_learners()
    g = _to_cuda(b)
    for name in ("obs", "action", "params", "reward", "next_obs"):  # the replays hold the same data
        assert torch.allclose(getattr(cpu.replay, name), getattr(gpu.replay, name).cpu())
    close = dict(rtol=1e-4, atol=1e-5)
    assert torch.allclose(cpu.q_values(cpu.q, b.obs, b.params), gpu.q_values(gpu.q, g.obs, g.params).cpu(), **close)
    assert torch.allclose(cpu.next_values(b.next_obs), gpu.next_values(g.next_obs).cpu(), **close)
    x_cpu = cpu.actor(b.obs).detach()
    x_gpu = gpu.actor(g.obs).detach()
    assert torch.allclose(x_cpu, x_gpu.cpu(), **close)
    assert torch.allclose(cpu.gradient_ascent(b.obs, x_cpu), gpu.gradient_ascent(g.obs, x_gpu).cpu(), **close)


def test_deep_learner_on_cuda_takes_the_cpus_q_step():
    # one Q step on the same minibatch and target: the loss, the clipped per-run norm and the new weights
    cpu, gpu, b = _fed_learners()
    g = _to_cuda(b)
    target = torch.rand(b.reward.shape, generator=torch.Generator().manual_seed(5))
    loss_c, q_c, norm_c = cpu._fit_q(cpu.q, cpu.q_optimizer, b, target)
    loss_g, q_g, norm_g = gpu._fit_q(gpu.q, gpu.q_optimizer, g, target.cuda())
    close = dict(rtol=1e-4, atol=1e-5)
    assert torch.allclose(loss_c, loss_g.cpu(), **close) and torch.allclose(norm_c, norm_g.cpu(), **close)
    assert torch.allclose(q_c, q_g.cpu(), **close)
    for p, r in zip(cpu.q.parameters(), gpu.q.parameters()):
        assert torch.allclose(p, r.cpu(), **close)


def test_deep_learner_updates_on_cuda_with_search_smoothing_and_priorities():
    # the preset's machinery whose draws differ between devices: every update runs on the device and
    # leaves finite weights and [R] diagnostics there
    _, gpu, _ = _fed_learners(actor_search=8, search_sigma=0.3, target_noise=0.2, prioritized=True)
    gen = torch.Generator(device="cuda").manual_seed(0)
    before = [p.detach().clone() for p in gpu.actor.parameters()]
    for _ in range(5):
        stats = gpu.update(gen)
    assert set(stats) == {"q_loss", "q_grad_norm", "actor_grad_norm"}
    assert all(v.device.type == "cuda" and v.shape == (3,) and torch.isfinite(v).all() for v in stats.values())
    assert all(torch.isfinite(p).all() for p in gpu.parameters())
    assert any(not torch.equal(p, q) for p, q in zip(before, gpu.actor.parameters()))


def _cli(tmp_path: Path, *overrides: str) -> dict:
    res = subprocess.run([sys.executable, "-m", "torchparam.run", "device=cuda", "figure=false", "progress=false",
                          *overrides, f"hydra.run.dir={tmp_path}"], cwd=ROOT, capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads((tmp_path / "summary.json").read_text())


def _updates(run_dir: Path) -> int:
    """The learner's update count in the run's final checkpoint."""
    state = torch.load(run_dir / "checkpoint.pt", map_location="cpu", weights_only=True)
    return int(state["agent"]["learner"]["_extra_state"]["updates"])


@pytest.mark.parametrize("task", [
    ["experiment=bench_platform"],  # Gymnasium copies on the CPU feeding a learner on the GPU
    ["agent=pdqn", "env=platform", "explorer=epsilon_ou_uniform", "evaluate.success_return=0.999"],  # all on the GPU
], ids=["gym", "native"])
def test_platform_agent_trains_and_evaluates_on_cuda(tmp_path, task):
    # learning from step 64 (the agent's default waits 500 steps), so that the GPU updates too
    s = _cli(tmp_path, *task, "runs=3", "steps=300", "agent.learning_starts=64", "agent.batch_size=32",
             "evaluate.every=150", "evaluate.episodes=2", "evaluate.final_episodes=5")
    assert s["status"] == "ok" and s["env_steps"] == 300
    assert len(s["final_greedy_return_per_run"]) == 3
    assert all(0.0 <= r <= 1.0 + 1e-6 for r in s["final_greedy_return_per_run"])
    assert all(0.0 <= x <= 1.0 for x in s["final_greedy_success_per_run"])
    curve = np.load(tmp_path / "metrics.npz")["eval_greedy_return"]
    assert curve.shape == (3, 2) and np.isfinite(curve).all()
    assert _updates(tmp_path) == 300 - 64 + 1  # one update a step from the 64th transition on


def test_goal_preset_trains_and_evaluates_on_cuda(tmp_path):
    s = _cli(tmp_path, "experiment=bench_goal", "runs=2", "steps=300", "evaluate.every=150", "evaluate.episodes=2",
             "evaluate.final_episodes=5")
    assert s["status"] == "ok" and s["env_steps"] == 300
    assert all(0.0 <= x <= 1.0 for x in s["final_greedy_success_per_run"])
    assert _updates(tmp_path) == 300 - 128 + 1  # the preset learns from its 128th transition on
