"""The examples run: a custom Gymnasium environment and a custom ExplorationModule under the library."""

import argparse
import copy
import importlib.util
import json
import math
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from torchparam.errors import ConfigError
from torchparam.explore.base import Transition
from torchparam.spaces import ParamActionSpace

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}


def load(name):
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is made
    spec.loader.exec_module(module)
    return module


def run(*args):
    res = subprocess.run([sys.executable, *args], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return res.stdout


@pytest.fixture(scope="module")
def goal_run(tmp_path_factory):
    """One checkpointed ``experiment=bench_goal`` training of 2 runs x 200 steps, read (never written) by the
    diagnostic examples' tests: one training for all of them."""
    out = tmp_path_factory.mktemp("goal_run")
    run("-m", "torchparam.run", "experiment=bench_goal", "runs=2", "steps=200", "evaluate.every=0",
        "evaluate.final_episodes=0", "progress=false", f"hydra.run.dir={out}")
    return out


@pytest.fixture(scope="module")
def swept_goal_run(tmp_path_factory):
    """``runs=1`` with an in-process sweep of two values: the checkpoint holds 2 runs, not ``cfg.runs``."""
    out = tmp_path_factory.mktemp("swept_goal_run")
    run("-m", "torchparam.run", "experiment=bench_goal", "runs=1", "steps=200", "evaluate.every=0",
        "evaluate.final_episodes=0", "progress=false", "+sweep.explorer.b0=[10,20]", f"hydra.run.dir={out}")
    return out


def test_the_diagnosis_examples_play_every_run_of_a_swept_checkpoint(swept_goal_run):
    d = str(swept_goal_run)
    outcomes = run("examples/goal_outcomes.py", d, "--episodes", "2", "--bins", "3")
    assert re.findall(r"^run (\d+): goal", outcomes, re.MULTILINE) == ["0", "1"]
    gap = run("examples/actor_gap.py", d, "--episodes", "2", "--draws", "4")
    assert re.findall(r"^run (\d+): gap", gap, re.MULTILINE) == ["0", "1"]
    policy = run("examples/target_policy.py", d, "--episodes", "2")
    per_run = re.search(r"^\s*online: success per run \[(.*)\]", policy, re.MULTILINE).group(1)
    assert len(per_run.split(", ")) == 2


def test_custom_env_passes_gymnasium_check_env():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # check_env warns about float32 bounds precision; only errors matter
        check_env(load("custom_env").Dart(), skip_render_check=True)


def test_custom_env_runs_under_the_librarys_agent():
    out = run("examples/custom_env.py", "--runs", "4", "--steps", "400")
    first, last = map(float, re.search(r"first fifth ([-\d.]+), last fifth ([-\d.]+)", out).groups())
    assert 0.5 < first <= 1.0 and 0.5 < last <= 1.0  # throws land near the target from the start (the example
    # learns to about 0.89 in 3000 steps: python examples/custom_env.py)


def test_custom_env_runs_from_the_command_line_by_module_id(tmp_path):
    out = run("-m", "torchparam.run", "env=gym", "env.id=examples.custom_env:Dart-v0", "env.rescale=true", "runs=2",
              "steps=60", f"hydra.run.dir={tmp_path}", "progress=false", "figure=false")
    assert "mean episode_return" in out


def test_custom_explorer_counts_actions_and_shrinks_widths():
    module = load("custom_explorer")
    ex = module.CountBonus(2, 3, 1)
    space = ParamActionSpace.uniform(3, 1, -100.0, 100.0)
    for _ in range(50):
        obs = torch.ones(2, 1)
        d = ex.act(obs, torch.zeros(2, 3), torch.zeros(2, 3, 1), space, torch.Generator().manual_seed(0))
        no = torch.zeros(2, dtype=torch.bool)
        ex.observe(Transition(obs, d.action, torch.zeros(2), obs, no, no))
    assert ex.counts.sum().item() == 100
    sigma = ex(torch.ones(2, 1), torch.zeros(2, 3)).sigma[..., 0]
    most = ex.counts.argmax(1)
    assert bool((sigma[torch.arange(2), most] < 25.0).all())
    assert "counts" in ex.state_dict()


def test_custom_explorer_example_runs():
    out = run("examples/custom_explorer.py", "--steps", "200")
    assert re.search(r"mean engagement [\d.]+ over 10 runs", out)


def test_custom_explorer_runs_and_sweeps_from_the_command_line_on_hydras_search_path(tmp_path):
    """docs/EXTENDING.md: a YAML file on the search path; its HPARAMS make it sweepable, its stats reach TensorBoard."""
    import json

    import numpy as np
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run("-m", "torchparam.run", "hydra.searchpath=[file://examples/conf]", "explorer=count_bonus", "runs=2",
        "steps=60", "+sweep.explorer.c=[0,1]", "figure=false", f"hydra.run.dir={tmp_path}")
    d = np.load(tmp_path / "metrics.npz")
    assert d["sweep_explorer.c"].tolist() == [0.0, 0.0, 1.0, 1.0] and "count_bonus_count_max" in d
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "ok"
    acc = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    assert "count_bonus/count_max" in acc.Tags()["scalars"]  # not count/bonus_count_max
    res = subprocess.run([sys.executable, "-m", "torchparam.run", "hydra.searchpath=[file://examples/conf]",
                          "explorer=count_bonus", "+sweep.explorer.counts=[1]", f"hydra.run.dir={tmp_path / 'x'}"],
                         cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "sweep.explorer.counts: not a per-run hyper-parameter" in res.stderr


def test_actor_gap_diagnoses_a_checkpointed_pdqn_run(goal_run):
    out = run("examples/actor_gap.py", str(goal_run), "--episodes", "3", "--draws", "8")
    assert f"{goal_run} at step 200: 3 greedy episodes per run, 8 draws per state" in out
    lines = [line for line in out.splitlines() if line.startswith("run ")]
    assert len(lines) == 2
    for r, line in enumerate(lines):
        gap, actor, draws, s_actor, s_draws = map(float, re.match(
            rf"run {r}: gap (\S+) \(scaled reward; over \d+ states\), greedy return (\S+) with the actor, (\S+) "
            r"with the draws; success (\S+) and (\S+)$", line).groups())
        assert gap >= 0 and 0 <= s_actor <= 1 and 0 <= s_draws <= 1 and actor <= 50 and draws <= 50
    calibration = [line for line in out.splitlines() if "first-state Q against the discounted return" in line]
    assert len(calibration) == 2
    for line in calibration:
        values = re.search(r"actor (\S+) vs (\S+), draws (\S+) vs (\S+)$", line).groups()
        assert all(abs(float(v)) < 10 for v in values)  # finite, in scaled units (a goal is 50 * 0.02)
    shares = re.findall(r"actor's ascent over 20 replay minibatches: gradient (\S+), search (\S+) \(x 10\), "
                        r"cosine (\S+)$", out, re.MULTILINE)
    assert len(shares) == 2  # the preset searches, its direction weighted 10
    for grad, search, cosine in shares:
        assert float(grad) >= 0 and float(search) >= 0 and -1 <= float(cosine) <= 1


def test_target_policy_plays_the_online_and_averaged_networks_of_a_checkpointed_run(goal_run):
    out = run("examples/target_policy.py", str(goal_run), "--episodes", "3")
    assert f"{goal_run} at step 200: 3 greedy episodes per run and policy, seed 0" in out
    scores = {name: [float(v) for v in values.split(", ")] for name, values in
              re.findall(r"^\s*(online|target|target actor): success per run \[(.*)\], mean \S+$", out, re.MULTILINE)}
    assert set(scores) == {"online", "target", "target actor"}
    assert all(len(v) == 2 and all(0 <= x <= 1 for x in v) for v in scores.values())
    diff = re.search(r"^target minus online: \[(.*)\], mean (\S+)$", out, re.MULTILINE).groups()
    want = np.subtract(scores["target"], scores["online"])
    # the printed scores and difference are each rounded to 3 places: they agree to one unit of the last
    np.testing.assert_allclose([float(v) for v in diff[0].split(", ")], want, atol=1.5e-3)


def test_target_policy_swaps_in_the_target_networks_and_leaves_the_learner_alone():
    from torchparam.learners import PDQNLearner

    policy = load("target_policy")
    learner = PDQNLearner(2, 3, ParamActionSpace.uniform(3, 1, -1.0, 1.0), hidden=(8,), actor_hidden=(8,),
                          generator=torch.Generator().manual_seed(0))
    with torch.no_grad():  # targets apart from the online networks, as after training
        for p in [*learner.q_target.parameters(), *learner.actor_target.parameters()]:
            p.add_(1.0)
    before = copy.deepcopy(learner.state_dict())
    played = policy.policies(learner)
    assert played["online"] is learner
    for name, q_from, actor_from in (("target", learner.q_target, learner.actor_target),
                                     ("target actor", learner.q, learner.actor_target)):
        for mine, want in zip(played[name].q.parameters(), q_from.parameters()):
            assert torch.equal(mine, want)
        for mine, want in zip(played[name].actor.parameters(), actor_from.parameters()):
            assert torch.equal(mine, want)
    for key, value in learner.state_dict().items():
        if isinstance(value, torch.Tensor):  # the extra state (update count, optimisers) is not a tensor
            assert torch.equal(value, before[key]), key


def test_actor_gap_ascent_shares_are_the_update_s_two_terms():
    """The gradient term is ``gradient_ascent``'s, the search term scales with ``search_weight``, and the
    cosine is the two terms' on the same minibatch and draws."""
    from torchparam.learners import Experience, PDQNLearner

    gap = load("actor_gap")
    space = ParamActionSpace.uniform(3, 1, -1.0, 1.0)
    out = {}
    for weight in (1.0, 4.0):
        learner = PDQNLearner(2, 2, space, hidden=(8,), actor_hidden=(8,), batch_size=16, learning_starts=16,
                              actor_search=4, search_sigma=0.5, search_weight=weight,
                              generator=torch.Generator().manual_seed(0))
        data = torch.Generator().manual_seed(1)
        for _ in range(20):
            learner.observe(Experience(torch.rand(2, 2, generator=data), torch.randint(0, 3, (2,), generator=data),
                                       torch.rand(2, 1, generator=data) * 2 - 1, torch.rand(2, generator=data),
                                       torch.rand(2, 2, generator=data), torch.ones(2, dtype=torch.bool),
                                       torch.zeros(2, dtype=torch.bool)))
        out[weight] = gap.ascent_shares(learner, 1, torch.Generator().manual_seed(2))
        obs = learner.replay.sample(16, torch.Generator().manual_seed(2)).obs
        grad = learner.gradient_ascent(obs, learner.actor(obs)).flatten(1).norm(dim=1)
        np.testing.assert_allclose(out[weight][0], grad.detach().numpy(), rtol=1e-6)
    np.testing.assert_allclose(out[4.0][0], out[1.0][0])
    np.testing.assert_allclose(out[4.0][1], 4 * out[1.0][1], rtol=1e-5)
    np.testing.assert_allclose(out[4.0][2], out[1.0][2], rtol=1e-5)
    assert (out[1.0][1] > 0).all() and (np.abs(out[1.0][2]) <= 1).all()


def test_actor_gap_draws_and_search_policy_agree_with_the_q_head():
    """The diagnosis's numbers are the Q-head's: column 0 is the actor's own parameters, the draws lie in
    the bounds, and the search policy plays the action and draw of the largest Q."""
    from torchparam.learners import PDQNLearner

    gap = load("actor_gap")
    space = ParamActionSpace(torch.tensor([[0.0, -1.0], [-2.0, -1.0], [-1.0, -1.0]]),
                             torch.tensor([[1.0, 1.0], [2.0, 1.0], [1.0, 1.0]]))
    learner = PDQNLearner(3, 4, space, param_sizes=[2, 1, 1], hidden=(8,), actor_hidden=(8,),
                          generator=torch.Generator().manual_seed(0))
    for p in learner.actor.parameters():  # an actor far from the middle of the ranges
        p.data.normal_(0, 1, generator=torch.Generator().manual_seed(1))
    obs = torch.randn(3, 4, generator=torch.Generator().manual_seed(2))
    q, candidates = gap.draws_q(learner, obs, 5, torch.Generator().manual_seed(3))
    assert q.shape == (3, 6, 3) and candidates.shape == (3, 6, 4)
    own = learner.actor(obs.unsqueeze(1)).squeeze(1).clamp(learner.param_low, learner.param_high)
    torch.testing.assert_close(candidates[:, 0], own)
    assert bool(((candidates >= learner.param_low) & (candidates <= learner.param_high)).all())
    for j in range(6):  # every column is Q of that candidate, evaluated on its own
        expected = learner.q_values(learner.q, obs.unsqueeze(1), candidates[:, j].unsqueeze(1)).squeeze(1)
        torch.testing.assert_close(q[:, j], expected)
    policy = gap.SearchPolicy(learner, 5, torch.Generator().manual_seed(3))
    act = policy(obs)
    best_q, best = q.max(dim=1)  # [R, K]
    assert act.action.tolist() == best_q.argmax(dim=1).tolist()
    rows = torch.arange(3)
    torch.testing.assert_close(policy.last_q, best_q[rows, act.action])
    torch.testing.assert_close(gap.actor_q(learner, obs, act), learner.q_values(
        learner.q, obs.unsqueeze(1), own.unsqueeze(1)).squeeze(1)[rows, act.action])
    torch.testing.assert_close(act.param, learner.env_params(act.action, candidates[rows, best[rows, act.action]]))


def test_actor_gap_play_pairs_each_first_state_q_with_the_discounted_return_that_followed():
    """Episodes of two steps paying 1 then 2, gamma 0.5, scale 0.1: every return 0.1 (1 + 0.5 * 2) = 0.2,
    and the Q recorded is the one of each episode's first state, not of its second."""
    from types import SimpleNamespace

    gap = load("actor_gap")

    class TwoSteps:
        runs = 2

        def __init__(self):
            self.t = 0

        def reset(self, generator):
            self.t = 0
            return torch.zeros(2, 1)

        def step(self, action, generator):
            self.t += 1
            first = self.t % 2 == 1
            done = torch.full((2,), not first)
            reward = torch.full((2,), 1.0 if first else 2.0)
            info = {"episode_return": torch.full((2,), float("nan") if first else 3.0)}
            return SimpleNamespace(obs=torch.full((2, 1), float(self.t % 2)), reward=reward, terminated=done,
                                   truncated=torch.zeros(2, dtype=torch.bool), info=info)

    returns, first_q, discounted = gap.play(lambda obs: obs, TwoSteps(), 3, torch.Generator(),
                                            q_of=lambda obs, action: obs[:, 0] + 5.0, gamma=0.5, reward_scale=0.1)
    assert returns.tolist() == [[3.0] * 3] * 2
    assert first_q.tolist() == [[5.0] * 3] * 2  # obs 0 at every first state, 1 at the second
    np.testing.assert_allclose(discounted, 0.2)


def test_goal_outcomes_tallies_every_episode_of_a_checkpointed_goal_run(goal_run):
    out = run("examples/goal_outcomes.py", str(goal_run), "--episodes", "20", "--bins", "3")
    assert f"{goal_run} at step 200: 20 greedy episodes per run" in out
    for r in range(2):
        shares = re.search(rf"run {r}: goal ([\d.]+).*caught ([\d.]+).*out ([\d.]+).*time_limit ([\d.]+)", out).groups()
        assert sum(map(float, shares)) == pytest.approx(1.0)
        bands = re.search(rf"run {r} success by start height: \[-15, -5\) (\S+), \[-5, 5\) (\S+), \[5, 15\) (\S+)$",
                          out, re.MULTILINE).groups()
        assert all(v == "nan" or 0 <= float(v) <= 1 for v in bands)


def test_goal_outcomes_bands_the_starts_and_counts_first_shots_by_hand():
    module = load("goal_outcomes")
    t = module.Tally()
    t.add("goal", [0, 0, 2], -14.0)
    t.add("caught", [1], 14.0)
    t.add("caught", [0, 1], 15.0)  # the top edge falls in the last band
    t.add("goal", [2], 1.0)
    assert t.outcomes == {"goal": 2, "caught": 2}
    assert t.steps["goal"] == [3, 1] and t.steps["caught"] == [1, 2]
    assert t.failure_last_action == {"shoot-goal-left": 2}
    assert (t.first_shot, t.first_shot_goals) == (2, 1)
    assert t.by_start(2) == [(-15.0, 0.0, 1, 1.0), (0.0, 15.0, 3, pytest.approx(1 / 3))]
    assert math.isnan(t.by_start(5)[1][3])  # [-9, -3): an empty band


def test_goal_open_loop_plays_plans_from_the_chosen_start_and_replays_the_best_on_fresh_seeds():
    import gymnasium

    from torchparam.envs.goal import ENV_ID, register_goal

    module = load("goal_open_loop")
    register_goal()
    env = gymnasium.make(ENV_ID).unwrapped
    assert module.plan_of(np.array([-3.0, 50.0, 9.0]), 2, 1) == [(0, 0.0), (0, 40.0), (1, 7.01)]  # clipped
    plan = [(0, 2.9), (0, 0.0), (1, -4.8)]
    by_hand = 0
    for seed in range(4):
        env.reset(seed=seed, options={"start_y": 12.5})
        for kind, value in plan:
            _, _, terminated, _, info = env.step(module.step_of(kind, value))
            if terminated:
                break
        by_hand += info["outcome"] == "goal"
    assert module.play(env, 12.5, plan, range(4)) == by_hand / 4
    found = module.search(env, -5.0, kicks=(2,), iterations=2, population=6, elite=2, seeds=1, check_seeds=3,
                          rng=np.random.default_rng(0))
    assert len(found.plan) == 3 and found.plan[-1][0] in (1, 2) and 0 <= found.search_success <= 1
    assert found.success == module.play(env, -5.0, found.plan, range(10_000, 10_003))
    out = run("examples/goal_open_loop.py", "--start-y", "-5", "--iterations", "1", "--population", "3",
              "--check-seeds", "2")
    assert re.match(r"start y -5: best plan kick-to [\d.]+, kick-to [\d.]+, shoot-goal-(left|right) \S+; "
                    r"success [\d.]+ on the search's seeds, [\d.]+ on 2 fresh ones$", out.strip())


def test_training_successes_counts_the_rewards_that_reach_the_threshold_per_window(tmp_path):
    import numpy as np

    count = load("training_successes").successes_per_window
    reward = np.array([[50.0, 0, -3, 50, 50, 49.9, 0], [0, 0, 0, 0, 0, 0, 50]])
    assert count(reward, 3, 50).tolist() == [[1, 2, 0], [0, 0, 1]]  # windows [0, 3), [3, 6), [6, 7)
    assert count(reward, 10, 49.9).tolist() == [[4], [1]]
    np.savez(tmp_path / "metrics.npz", reward=reward)
    out = run("examples/training_successes.py", str(tmp_path), "--window", "3")
    assert out.splitlines()[1:] == ["        0: 1, 0", "        3: 2, 0", "        6: 0, 1"]


def fake_block(path, steps, values, final=None, env_steps=None, seed=None):
    path.mkdir()
    np.savez(path / "metrics.npz", eval_step=np.array(steps), eval_greedy_success=np.array(values),
             eval_greedy_return=10 * np.array(values))
    if final is not None:
        summary = {"env_steps": env_steps, "final_greedy_success_per_run": final}
        (path / "summary.json").write_text(json.dumps(summary | ({} if seed is None else {"config": {"seed": seed}})))
    return path


def test_benchmark_curves_averages_each_block_over_its_runs_by_hand(tmp_path):
    module = load("benchmark_curves")
    a = fake_block(tmp_path / "a", [10, 20], [[0.2, 0.6], [0.4, 1.0]], final=[0.5, 0.7], env_steps=20)
    b = fake_block(tmp_path / "b", [10, 20, 30], [[0.1, 0.2, 0.3]])  # interrupted: no summary
    rows = module.main([f"first={a}", f"second={b}", "--figure", str(tmp_path / "f.png"),
                        "--json", str(tmp_path / "c.json")])
    sd, sd2 = round(0.1 * 2 ** 0.5, 6), round(0.2 * 2 ** 0.5, 6)  # the sample sd of two values 0.2 (0.4) apart
    assert rows["first"] == {"runs": 2, "steps": [10, 20], "mean": [0.3, 0.8], "sd": [sd, sd2],
                             "per_run": [[0.2, 0.6], [0.4, 1.0]], "final_step": 20,
                             "final_per_run": [0.5, 0.7], "final_mean": 0.6, "final_sd": sd}
    assert rows["second"] == {"runs": 1, "steps": [10, 20, 30], "mean": [0.1, 0.2, 0.3], "sd": [0.0, 0.0, 0.0],
                              "per_run": [[0.1, 0.2, 0.3]]}
    assert json.loads((tmp_path / "c.json").read_text()) == rows
    assert (tmp_path / "f.png").stat().st_size > 1000
    near_one = module.Curve(np.array([10]), np.array([[0.99946]]), 10, np.array([0.99946, 0.99946])).row()
    assert "| 0.999 | 0.999 +- 0.000 at 10 |" in module.table({"x": near_one})  # rounded once, not 1.000
    assert module.read_curve(a, "return").values.tolist() == [[2.0, 6.0], [4.0, 10.0]]
    assert module.read_curve(a, "return").final is None  # the summary has no final return


def test_benchmark_curves_draws_kept_rows_beside_new_blocks_and_refuses_a_label_twice(tmp_path):
    module = load("benchmark_curves")
    a = fake_block(tmp_path / "a", [10, 20], [[0.2, 0.6], [0.4, 1.0]], final=[0.5, 0.7], env_steps=20)
    b = fake_block(tmp_path / "b", [10, 20], [[0.0, 0.5]])
    first = module.main([f"first={a}", "--json", str(tmp_path / "first.json")])
    old = {"runs": 3, "steps": [10], "mean": [0.5], "sd": [0.1]}  # a row of an older file: no per_run
    (tmp_path / "old.json").write_text(json.dumps({"old": old}))
    rows = module.main(["--kept", str(tmp_path / "first.json"), "--kept", str(tmp_path / "old.json"), f"second={b}",
                        "--figure", str(tmp_path / "f.png")])
    assert list(rows) == ["first", "old", "second"]
    assert rows["first"] == first["first"] and rows["old"] == old and rows["second"]["mean"] == [0.0, 0.5]
    assert (tmp_path / "f.png").stat().st_size > 1000
    assert module.main(["--kept", str(tmp_path / "old.json")]) == {"old": old}  # a figure redrawn from its JSON alone
    both = tmp_path / "both.json"
    module.main(["--kept", str(tmp_path / "old.json"), f"second={b}", "--json", str(both)])
    assert module.main(["--kept", f"{both}#second"]) == {"second": rows["second"]}  # one row of a file
    with pytest.raises(ValueError, match=r"#third: expected a label of .*both.json, one of \['old', 'second'\]; "
                                         r"got 'third'"):
        module.main(["--kept", f"{both}#third"])
    with pytest.raises(ValueError, match=r"first=.*: label 'first' is already drawn"):
        module.main(["--kept", str(tmp_path / "first.json"), f"first={b}"])
    with pytest.raises(ValueError, match=r"--kept .*first.json: label 'first' is already drawn"):
        module.main(["--kept", str(tmp_path / "first.json"), "--kept", str(tmp_path / "first.json")])
    (tmp_path / "bad.json").write_text(json.dumps({"x": {"runs": 1, "steps": [1], "mean": [0], "sd": [0],
                                                         "final_mean": 0.5}}))
    with pytest.raises(ValueError, match=r"bad.json: row 'x' lacks \['final_step', 'final_sd'\]"):
        module.main(["--kept", str(tmp_path / "bad.json")])
    (tmp_path / "int.json").write_text(json.dumps({"x": 5}))
    with pytest.raises(ValueError, match=r"int.json: row 'x' is a int, expected an object with \['runs'"):
        module.main(["--kept", str(tmp_path / "int.json")])
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="expected an object of rows by label"):
        module.main(["--kept", str(tmp_path / "list.json")])
    with pytest.raises(SystemExit):
        module.main([])


def test_benchmark_curves_pairs_blocks_run_by_run_by_hand_and_says_why_others_do_not_pair(tmp_path, capsys):
    module = load("benchmark_curves")
    steps, curve = [10, 20], [[0.1, 0.2]] * 3
    base = fake_block(tmp_path / "base", steps, curve, final=[0.5, 0.6, 0.7], env_steps=20, seed=7)
    new = fake_block(tmp_path / "new", steps, curve, final=[0.6, 0.6, 0.9], env_steps=20, seed=7)
    other_seed = fake_block(tmp_path / "s8", steps, curve, final=[0.6, 0.6, 0.9], env_steps=20, seed=8)
    small = fake_block(tmp_path / "small", steps, [[0.1, 0.2]], final=[0.9], env_steps=20, seed=7)
    unfinished = fake_block(tmp_path / "unfinished", steps, curve)
    rows = module.main([f"base={base}", f"new={new}", f"s8={other_seed}", f"small={small}", f"cut={unfinished}",
                        "--paired", "base"])
    assert rows["base"]["seeds"] == [[7, 3]] and "seeds" not in rows["cut"]
    pairs = module.paired(rows, "base")
    d = pairs["new"]
    assert isinstance(d, dict) and d["differences"] == [0.1, 0.0, 0.2] and d["mean"] == 0.1
    assert (d["ahead"], d["behind"], d["seeds_checked"]) == (1 + 1, 0, True)
    se = (((0.1 - 0.1) ** 2 + (0.0 - 0.1) ** 2 + (0.2 - 0.1) ** 2) / 2) ** 0.5 / 3 ** 0.5  # sd 0.1 over sqrt(3)
    assert d["se"] == pytest.approx(se) and d["t"] == pytest.approx(0.1 / se)
    assert d["p"] == pytest.approx(0.2254, abs=1e-4)  # t = sqrt(3), 2 df: 1 - t / sqrt(2 + t^2) = 1 - sqrt(3/5)
    assert pairs["s8"] == "not paired: [seed, runs] [[8, 3]] against [[7, 3]]"
    assert pairs["small"].startswith("not paired: 1 runs against 3")
    assert pairs["cut"] == "not paired: no final evaluation per run"
    out = capsys.readouterr().out
    assert "| new | +0.100, +0.000, +0.200 | +0.100 (0.058) | 1.73 | 0.225 | 2 / 0 of 3 |" in out
    kept = tmp_path / "kept.json"
    module.main([f"base={base}", "--json", str(kept)])
    (tmp_path / "old.json").write_text(json.dumps({"old": {k: v for k, v in rows["new"].items() if k != "seeds"}}))
    again = module.paired(module.main(["--kept", str(kept), "--kept", str(tmp_path / "old.json")]), "base")
    assert again["old"]["seeds_checked"] is False and again["old"]["mean"] == 0.1  # a kept row without seeds
    with pytest.raises(ValueError, match=r"--paired cut: expected a block with a final evaluation per run"):
        module.paired(rows, "cut")
    capsys.readouterr()
    with pytest.raises(ValueError, match=r"--paired cut"):
        module.main([f"base={base}", f"cut={unfinished}", "--paired", "cut"])
    assert capsys.readouterr().out == ""  # refused before the first table is printed
    # pooled blocks pair only block for block: seeds 7 (1 run) + 8 (2 runs) is not 7 (2 runs) + 8 (1 run)
    blocks = {name: fake_block(tmp_path / name, steps, [[0.1, 0.2]] * runs, final=[0.5] * runs, env_steps=20,
                               seed=seed) for name, seed, runs in (("p7", 7, 1), ("p8", 8, 2), ("q7", 7, 2),
                                                                   ("q8", 8, 1), ("r7", 7, 1), ("r8", 8, 2))}
    b = blocks
    pooled = module.main([f"p={b['p7']},{b['p8']}", f"q={b['q7']},{b['q8']}", f"r={b['r7']},{b['r8']}"])
    assert pooled["p"]["seeds"] == [[7, 1], [8, 2]]
    pooled_pairs = module.paired(pooled, "p")
    assert isinstance(pooled_pairs["q"], str) and pooled_pairs["q"].startswith("not paired: [seed, runs]")
    assert isinstance(pooled_pairs["r"], dict) and pooled_pairs["r"]["seeds_checked"]
    with pytest.raises(ValueError, match=r"--paired nope: expected the label of a block, one of \['base', 'cut'"):
        module.paired(rows, "nope")


def test_benchmark_curves_pairs_curve_points_at_a_step_and_refuses_a_step_the_base_lacks(tmp_path, capsys):
    module = load("benchmark_curves")
    base = fake_block(tmp_path / "base", [10, 20], [[0.1, 0.2], [0.3, 0.4], [0.5, 0.5]], final=[0.5, 0.6, 0.7],
                      env_steps=20, seed=7)
    new = fake_block(tmp_path / "new", [10, 20], [[0.2, 0.2], [0.3, 0.6], [0.4, 0.9]], final=[0.5, 0.6, 0.7],
                     env_steps=20, seed=7)
    late = fake_block(tmp_path / "late", [15, 20], [[0.1, 0.2]] * 3, env_steps=20, seed=7)
    rows = module.main([f"base={base}", f"new={new}", f"late={late}", "--paired", "base", "--paired-at", "10",
                        "--paired-at", "20"])
    at10 = module.paired(rows, "base", at=10)
    d = at10["new"]
    assert isinstance(d, dict) and d["differences"] == pytest.approx([0.1, 0.0, -0.1]) and d["mean"] == pytest.approx(0)
    assert (d["ahead"], d["behind"]) == (1, 1)
    assert at10["late"].startswith("not paired: no curve point at step 10")
    at20 = module.paired(rows, "base", at=20)["new"]
    assert isinstance(at20, dict) and at20["differences"] == pytest.approx([0.0, 0.2, 0.4])
    assert module.paired(rows, "base", at=20)["late"]["differences"] == pytest.approx([0.0, -0.2, -0.3])
    out = capsys.readouterr().out
    assert out.index("| block minus base, at 10 steps |") < out.index("| block minus base, at 20 steps |") \
        < out.index("| block minus base, final |")
    assert "| new | +0.100, +0.000, -0.100 | +0.000 (0.058) |" in out
    with pytest.raises(ValueError, match=r"--paired-at 15: expected block 'base' to have a per-run curve point at "
                                         r"that step, got no curve point at step 15 \(its steps: \[10, 20\]\)"):
        module.main([f"base={base}", f"new={new}", "--paired", "base", "--paired-at", "15"])
    assert capsys.readouterr().out == ""  # refused before the first table is printed
    kept = {"old": {k: v for k, v in rows["new"].items() if k != "per_run"},
            "short": rows["new"] | {"per_run": rows["new"]["per_run"][:2]},
            "ragged": rows["new"] | {"per_run": [[0.1], [0.2, 0.3], [0.4, 0.5]]},
            "cut_final": rows["new"] | {"final_per_run": [0.5, 0.6]}}
    (tmp_path / "old.json").write_text(json.dumps(kept))
    again = module.main(["--kept", str(tmp_path / "old.json"), f"base={base}"])
    at10 = module.paired(again, "base", at=10)
    assert at10["old"].startswith("not paired: no per-run curve")
    assert at10["short"] == "not paired: a per-run curve of 2 runs in a row of 3 runs"
    assert at10["ragged"] == "not paired: a per-run curve with rows of other lengths than its 2 steps"
    assert module.paired(again, "base")["cut_final"] == "not paired: a final evaluation of 2 runs in a row of 3 runs"
    # a base stopped before its final evaluation still pairs its curve points, once per step asked
    cut = fake_block(tmp_path / "cut", [10, 20], [[0.1, 0.2]] * 3)
    capsys.readouterr()
    module.main([f"cut={cut}", f"new={new}", "--paired", "cut", "--paired-at", "10", "--paired-at", "10"])
    out = capsys.readouterr().out
    assert out.count("| block minus cut, at 10 steps |") == 1 and "| block minus cut, final |" not in out
    assert "(no final table: block 'cut' has no final evaluation per run)" in out
    with pytest.raises(ValueError, match=r"--paired cut: expected a block with a final evaluation per run"):
        module.main([f"cut={cut}", f"new={new}", "--paired", "cut"])
    with pytest.raises(SystemExit):
        module.main([f"base={base}", "--paired-at", "10"])
    assert "--paired-at 10: expected --paired LABEL too" in capsys.readouterr().err


def test_benchmark_curves_names_what_a_directory_lacks(tmp_path):
    module = load("benchmark_curves")
    with pytest.raises(ValueError, match="found none"):
        module.read_curve(tmp_path)
    np.savez(tmp_path / "metrics.npz", reward=np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"arrays eval_step and eval_greedy_success, found \[\].*success_return"):
        module.read_curve(tmp_path)
    with pytest.raises(ValueError, match="metric: expected one of"):
        module.read_curve(tmp_path, "reward")
    with pytest.raises(argparse.ArgumentTypeError, match=r"expected LABEL=RUN_DIR\[,RUN_DIR...\], got 'nolabel'"):
        module.parse_pair("nolabel")


def test_benchmark_curves_pools_blocks_of_one_protocol_and_refuses_other_steps(tmp_path):
    module = load("benchmark_curves")
    a = fake_block(tmp_path / "a", [10, 20], [[0.2, 0.6]], final=[0.5], env_steps=20)
    b = fake_block(tmp_path / "b", [10, 20], [[0.4, 1.0], [0.0, 0.2]], final=[0.7, 0.3], env_steps=20)
    c = fake_block(tmp_path / "c", [10, 20], [[1.0, 1.0]])  # no final evaluation
    d = fake_block(tmp_path / "d", [10, 30], [[1.0, 1.0]])
    rows = module.main([f"ab={a},{b}", f"ac={a},{c}"])
    assert rows["ab"]["runs"] == 3 and rows["ab"]["mean"] == [0.2, 0.6]
    assert rows["ab"]["final_per_run"] == [0.5, 0.7, 0.3] and rows["ab"]["final_mean"] == 0.5
    assert rows["ac"]["mean"] == [0.6, 0.8] and "final_mean" not in rows["ac"]  # not every block has a final
    with pytest.raises(ValueError, match=r"ad: expected every pooled block's curve at the same steps, got \[10, 20\] "
                                         r"and \[10, 30\]"):
        module.main([f"ad={a},{d}"])


def test_benchmark_curves_reads_a_real_runs_curve_and_final_evaluation(tmp_path):
    run("-m", "torchparam.run", "experiment=bench_platform", "runs=2", "steps=200", "evaluate.every=100",
        "evaluate.episodes=2", "evaluate.final_episodes=3", "progress=false", f"hydra.run.dir={tmp_path}")
    out = run("examples/benchmark_curves.py", f"platform={tmp_path}")
    summary = json.loads((tmp_path / "summary.json").read_text())
    final = f"{summary['final_greedy_success']:.3f}"
    assert re.search(rf"\| platform \| 2 \| [\d.]+, [\d.]+ \| {final} \+- [\d.]+ at 200 \|", out), out


@pytest.mark.parametrize("script, args, message", [
    # Hydra skips a missing optional recipe: --explorers kalman trained the paper's task instead, without a word
    ("examples/train_platform.py", ["--explorers", "kalman"],
     "--explorers kalman: no conf/experiment/platform_NAME.yaml; expected some of ['epsilon', 'fixed', 'meta', "
     "'meta_state']"),
    ("examples/train_platform.py", ["--eval-every", "0"], "--eval-every must be at least 1, got 0"),  # 1 % 0
    ("examples/train_deep.py", ["--eval-every", "0"], "--eval-every must be at least 1, got 0"),
    ("examples/actor_gap.py", ["no_run", "--draws", "0"], "--draws must be at least 1, got 0"),  # an IndexError
    ("examples/target_policy.py", ["no_run", "--episodes", "0"], "--episodes must be at least 1, got 0"),
    # the grid was written into the explorer's buffers without the library's checks
    ("examples/kalman_search.py", ["--beta=-1", "--seeds", "1"], "explorer.beta must be a finite number >= 0, got -1"),
    ("examples/kalman_search.py", ["--phi", "x"], "--beta, --phi and --nu take comma-separated numbers"),
])
def test_training_examples_refuse_arguments_that_cannot_work_before_training(script, args, message):
    res = subprocess.run([sys.executable, script, *args], cwd=ROOT, env=ENV, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr, res.stderr


def test_the_meta_search_grid_refuses_unknown_keys_words_and_numbers():
    """A typo (tau=3) was ignored and reading=integratd ran as direct, both without a word."""
    parse = load("meta_search").parse_grid
    assert parse("reading=integrated,direct;tau2=10,50") == {"reading": ["integrated", "direct"], "tau2": [10.0, 50.0]}
    for text, message in [("tau=3,10", "--grid 'tau=3,10': expected KEY=V1,V2 with KEY one of ['alpha_actor'"),
                          ("reading=integratd", "--grid reading: expected values among ['integrated', 'direct'], "
                                                "got ['integratd']"),
                          ("mu=x", "--grid mu: expected numbers, got 'x'")]:
        with pytest.raises(SystemExit, match=re.escape(message)):
            parse(text)


def test_the_meta_search_checks_the_values_it_writes_into_the_explorer():
    with pytest.raises(ConfigError, match=re.escape("explorer.sigma_zero must lie in (0, explorer.sigma_max = 20.0], "
                                                    "got 50.0")):
        load("meta_search").simulate([{"sigma_zero": 50.0}], seeds=1, steps=5)
