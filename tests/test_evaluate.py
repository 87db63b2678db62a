"""Greedy evaluation: the returns it counts, and the sink that gives a run its learning curve and final score."""

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from torchparam.envs.base import StepResult, TensorEnv
from torchparam.errors import CheckpointError
from torchparam.evaluate import GreedyEvaluation, evaluate_greedy
from torchparam.spaces import ParamAction, ParamActionSpace

ROOT = Path(__file__).resolve().parents[1]


class Countdown(TensorEnv):
    """Episodes of ``length`` steps; reward 1 for action 1, 0 for action 0; run r's episodes last r + 1 steps."""

    def __init__(self, runs):
        self.runs, self.obs_dim, self.space = runs, 1, ParamActionSpace.uniform(2, 1, -1.0, 1.0)
        self.left = torch.arange(runs) + 1

    def reset(self, generator=None):
        self.left = torch.arange(self.runs) + 1
        return torch.ones(self.runs, 1)

    def step(self, action, generator=None):
        self.left = self.left - 1
        done = self.left == 0
        self.left = torch.where(done, torch.arange(self.runs) + 1, self.left)
        obs = torch.ones(self.runs, 1)
        return StepResult(obs, action.action.float(), done, torch.zeros_like(done), obs, {})


class Always:
    def __init__(self, runs, k):
        self.runs, self.k = runs, k

    def greedy(self, obs):
        return ParamAction(torch.full((obs.shape[0],), self.k), torch.zeros(obs.shape[0], 1))


def test_greedy_returns_sum_each_episodes_rewards_run_by_run():
    returns = evaluate_greedy(Always(3, 1), Countdown(3), episodes=4)
    assert returns.tolist() == [[1.0] * 4, [2.0] * 4, [3.0] * 4]
    assert evaluate_greedy(Always(3, 0), Countdown(3), episodes=2).abs().sum() == 0


def _experiment(agent, t: int = 0) -> SimpleNamespace:
    """What the evaluation sink reads of an Experiment: its agent, step count and generator."""
    return SimpleNamespace(agent=agent, t=t, generator=torch.Generator())


def test_the_sink_scores_success_and_keeps_a_curve_that_a_resume_continues():
    ev = GreedyEvaluation(lambda: Countdown(2), seed=0, every=10, episodes=3, final_episodes=5, success_return=2.0)
    exp = _experiment(Always(2, 1))
    for t0 in range(0, 30, 5):
        exp.t = t0 + 5
        ev.on_steps(exp, t0, 5)
    assert ev.curve_steps == [10, 20, 30]
    ev.on_end(exp, "ok")
    assert ev.results["final_greedy_return_per_run"] == [1.0, 2.0] and ev.results["final_greedy_return"] == 1.5
    assert ev.results["final_greedy_success_per_run"] == [0.0, 1.0] and ev.results["env_steps"] == 30
    # numpy's sd over the two runs (ddof 0): |1 - 2| / 2 and |0 - 1| / 2
    assert ev.results["final_greedy_return_sd_over_runs"] == 0.5
    assert ev.results["final_greedy_success_sd_over_runs"] == 0.5
    saved = ev.arrays()
    assert saved["eval_step"].tolist() == [10, 20, 30] and saved["eval_greedy_return"].tolist() == [[1.0] * 3,
                                                                                                       [2.0] * 3]
    # run 0 returns 1 (below 2), run 1 returns 2: every point's successes, as the final score's
    assert saved["eval_greedy_success"].tolist() == [[0.0] * 3, [1.0] * 3]
    again = GreedyEvaluation(lambda: Countdown(2), seed=0, every=10, success_return=2.0)
    again.load(saved, upto=20)
    assert again.curve_steps == [10, 20] and [c.tolist() for c in again.curve_success] == [[0.0, 1.0]] * 2
    assert [c.tolist() for c in again.curve] == [[1.0, 2.0]] * 2  # the returns come back too
    older = {k: v for k, v in saved.items() if k != "eval_greedy_success"}  # a run saved before successes
    again.load(older, upto=20)
    assert len(again.curve_success) == 2 and np.isnan(np.stack(again.curve_success)).all()
    exp.t = 40
    again.on_steps(exp, 35, 5)
    assert again.arrays()["eval_greedy_success"][:, -1].tolist() == [0.0, 1.0]
    plain = GreedyEvaluation(lambda: Countdown(2), seed=0, every=10)  # no success_return: no successes
    plain.on_steps(exp, 35, 5)
    assert set(plain.arrays()) == {"eval_step", "eval_greedy_return"}


@pytest.mark.parametrize("change, match", [
    (dict(eval_greedy_success=np.zeros((2, 2))),
     r"eval_greedy_success must be \[2, 3\] as eval_greedy_return, got \[2, 2\]"),
    (dict(eval_greedy_return=np.zeros((2, 4))),
     r"eval_greedy_return must be \[2, 3\] for eval_step \[3\], got \[2, 4\]"),
    (dict(eval_greedy_return=np.zeros((3, 3)), eval_greedy_success=np.zeros((3, 3))),
     r"must be \[2, 3\].*got \[3, 3\]")])
def test_a_resume_refuses_a_saved_curve_of_the_wrong_shape(change, match):
    saved = {"eval_step": np.array([10, 20, 30]), "eval_greedy_return": np.zeros((2, 3)),
             "eval_greedy_success": np.zeros((2, 3)), **change}
    with pytest.raises(CheckpointError, match=match):
        GreedyEvaluation(lambda: Countdown(2), seed=0, every=10, success_return=1.0).load(saved, upto=30, runs=2)


@pytest.mark.parametrize("status", ["interrupted", "failed"])
def test_an_interrupted_or_failed_run_reports_no_final_score(status):
    ev = GreedyEvaluation(lambda: Countdown(1), seed=0, final_episodes=5)
    exp = _experiment(Always(1, 1), t=7)
    ev.on_end(exp, status)
    assert ev.results == {"env_steps": 7}


@pytest.mark.parametrize("key, value", [("every", -1), ("episodes", 0), ("final_episodes", 1.5)])
def test_bad_evaluation_settings_are_refused_by_name(key, value):
    with pytest.raises(ValueError, match=rf"evaluate.{key} must be"):
        GreedyEvaluation(lambda: Countdown(1), seed=0, **{key: value})


def test_the_cli_writes_the_curve_and_the_final_greedy_scores(tmp_path):
    # short: a batched Platform step of a random policy takes ~0.2 s at 2 runs (~70 substeps of small tensor ops)
    res = subprocess.run([sys.executable, "-m", "torchparam.run", "env=platform", "env.max_steps=10", "runs=2",
                          "steps=40", "figure=false",
                          "evaluate.every=20", "evaluate.episodes=2", "evaluate.final_episodes=3",
                          "evaluate.success_return=0.99", f"hydra.run.dir={tmp_path}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["env_steps"] == 40 and len(s["final_greedy_return_per_run"]) == 2
    assert s["final_greedy_return"] == pytest.approx(np.mean(s["final_greedy_return_per_run"]))
    assert 0.0 <= s["final_greedy_success"] <= 1.0
    d = np.load(tmp_path / "metrics.npz")
    assert d["eval_step"].tolist() == [20, 40] and d["eval_greedy_return"].shape == (2, 2)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0})
    ea.Reload()
    curve = [(e.step, e.value) for e in ea.Scalars("eval/greedy_return")]
    assert curve == [(20, pytest.approx(d["eval_greedy_return"][:, 0].mean())),
                     (40, pytest.approx(d["eval_greedy_return"][:, 1].mean()))]
    success = [(e.step, e.value) for e in ea.Scalars("eval/greedy_success")]
    assert d["eval_greedy_success"].shape == (2, 2)
    assert success == [(20, pytest.approx(d["eval_greedy_success"][:, 0].mean())),
                       (40, pytest.approx(d["eval_greedy_success"][:, 1].mean()))]
    assert "step 20: greedy return" in res.stdout and "(mean of 2 runs, 2 episodes each), success" in res.stdout


def test_each_curve_point_reaches_tensorboard_when_it_is_taken_not_at_the_end():

    from torchparam.sinks import TensorBoard

    written = []
    writer = SimpleNamespace(add_scalar=lambda tag, value, step: written.append((tag, step, value)))
    dashboard = SimpleNamespace(writer=writer, write=lambda means, step: None)
    evaluation = SimpleNamespace(curve_steps=[50], curve=[np.array([1.0, 3.0])])  # a resumed run's first point
    sink = TensorBoard(dashboard, 1000, SimpleNamespace(evaluation=evaluation), {}, figure=False)
    exp = SimpleNamespace(t=50)
    sink.on_start(exp)
    sink.on_steps(exp, 49, 1)
    assert written == []  # the resumed run's point was written by the process that took it
    evaluation.curve_steps.append(100)
    evaluation.curve.append(np.array([2.0, 6.0]))
    exp.t = 100
    sink.on_steps(exp, 99, 1)
    assert written == [("eval/greedy_return", 100, 4.0)]
    sink.on_steps(exp, 100, 1)
    assert len(written) == 1  # once
    evaluation.curve_success = [np.array([0.0, 0.0]), np.array([0.0, 0.0]), np.array([0.5, 1.0])]
    evaluation.curve_steps.append(150)
    evaluation.curve.append(np.array([3.0, 5.0]))
    exp.t = 150
    sink.on_steps(exp, 149, 1)
    assert written[1:] == [("eval/greedy_return", 150, 4.0), ("eval/greedy_success", 150, 0.75)]


class Weighted:
    """Greedy action ``w[learner]`` for every run of that learner; ``w`` ``[N]`` is its whole policy state."""

    def __init__(self, runs, w):
        self.runs, self.w = runs, torch.tensor(w)

    def greedy(self, obs):
        action = self.w.repeat_interleave(self.runs // len(self.w)).long()
        return ParamAction(action, torch.zeros(obs.shape[0], 1))

    def policy_state(self):
        return {"w": self.w.clone()}

    def load_policy_state(self, state):
        self.w = state["w"].clone()


def _curve(ev, exp, weights):
    """One curve point per entry of ``weights`` (every 10 steps), the agent's policy set to it before."""
    for w in weights:
        exp.agent.w = torch.tensor(w)
        exp.t += 10
        ev.on_steps(exp, exp.t - 10, 10)


def test_keep_best_keeps_each_learners_earliest_best_point_and_scores_it_at_the_end():
    exp = _experiment(Weighted(2, [0, 0]))
    ev = GreedyEvaluation(lambda: Countdown(2), seed=0, every=10, episodes=2, final_episodes=3, success_return=1.0,
                          keep_best=True)
    # action 1 scores (return = episode length >= 1), action 0 never: run 0 is best at 10, run 1 at 20; the
    # tie at 40 keeps the earlier point, and the last policy scores nothing
    _curve(ev, exp, [[1, 0], [0, 1], [0, 0], [1, 1], [0, 0]])
    assert ev.best_step.tolist() == [10, 20] and ev.best_score.tolist() == [1.0, 1.0]
    ev.on_end(exp, "ok")
    r = ev.results
    assert r["final_greedy_success_per_run"] == [0.0, 0.0] and r["best_greedy_success_per_run"] == [1.0, 1.0]
    assert r["best_greedy_return_per_run"] == [1.0, 2.0] and r["best_greedy_success"] == 1.0
    assert r["best_step_per_run"] == [10, 20]
    assert r["best_greedy_return_sd_over_runs"] == 0.5 and r["best_greedy_success_sd_over_runs"] == 0.0
    assert exp.agent.w.tolist() == [0, 0]  # the last policy is put back (the checkpoint saves it after)
    saved = ev.arrays()
    assert saved["best_step"].tolist() == [10, 20] and saved["best_policy.w"].tolist() == [1, 1]
    assert saved["best_score"].dtype == np.float64  # kept exactly: a resume's ties compare as the first run's did
    # a resume goes on from the saved best: a later, better point still wins, a worse one does not
    again = GreedyEvaluation(lambda: Countdown(2), seed=0, every=10, success_return=1.0, keep_best=True)
    again.load(saved, upto=50, runs=2)
    assert again.best_step.tolist() == [10, 20] and again.best_policy["w"].tolist() == [1, 1]
    assert again.best_score.tolist() == [1.0, 1.0]
    exp.agent.w, exp.t = torch.tensor([1, 0]), 60  # at 60: a tie for run 0, worse for run 1
    again.on_steps(exp, 50, 10)
    assert again.curve_steps[-1] == 60 and again.best_step.tolist() == [10, 20]  # the saved points stay best
    assert again.best_policy["w"].tolist() == [1, 1]


def test_keep_best_ranks_by_return_without_success_and_by_the_learners_runs_in_shared_mode():
    exp = _experiment(Weighted(2, [0]))  # one learner for both runs
    ev = GreedyEvaluation(lambda: Countdown(2), seed=0, every=10, episodes=1, final_episodes=2, keep_best=True)
    _curve(ev, exp, [[1], [0]])
    assert ev.best_step.tolist() == [10] and ev.best_score.tolist() == [1.5]  # the mean return of its 2 runs
    ev.on_end(exp, "ok")
    assert ev.results["best_step_per_run"] == [10, 10] and ev.results["best_greedy_return_per_run"] == [1.0, 2.0]
    assert "best_greedy_success" not in ev.results


def test_keep_best_is_refused_without_a_curve_or_without_weights_to_keep():
    from torchparam.errors import ConfigError
    from torchparam.evaluate import load_best_policy

    with pytest.raises(ConfigError, match=r"evaluate.keep_best .* needs evaluate.every > 0, got 0"):
        GreedyEvaluation(lambda: Countdown(1), seed=0, keep_best=True)
    with pytest.raises(ConfigError, match="evaluate.keep_best must be true or false, got 'yes'"):
        GreedyEvaluation(lambda: Countdown(1), seed=0, every=10, keep_best="yes")
    ev = GreedyEvaluation(lambda: Countdown(1), seed=0, every=10, keep_best=True)
    exp = _experiment(Always(1, 1), t=10)
    with pytest.raises(ConfigError, match="evaluate.keep_best keeps a deep agent's weights.*Always has no policy"):
        ev.on_steps(exp, 0, 10)
    with pytest.raises(CheckpointError, match="no best_policy.* weights: the run did not set evaluate.keep_best"):
        load_best_policy({"eval_step": np.array([10])})


# the native Platform (a Gymnasium environment cannot be checkpointed, so its resumed runs start new episodes)
# (kept small: the native Platform's sub-steps are slow at two runs; seed 6 puts one run's best before the
# last point and the other's at it)
KEEP_BEST = ["agent=pdqn", "env=platform", "runs=2", "seed=6", "agent.learning_starts=16", "agent.batch_size=16",
             "evaluate.every=30", "evaluate.episodes=2", "evaluate.final_episodes=3", "evaluate.keep_best=true"]


def run_keep_best(out, *extra):
    res = subprocess.run([sys.executable, "-m", "torchparam.run", f"hydra.run.dir={out}", *extra],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def keep_best_run(tmp_path_factory):
    """One 90-step ``evaluate.keep_best`` training of the deep agent, read by the two tests below."""
    out = tmp_path_factory.mktemp("keep_best") / "whole"
    return out, run_keep_best(out, *KEEP_BEST, "steps=90")


def test_the_cli_keeps_the_best_policy_of_a_deep_agent(keep_best_run):
    from torchparam.checkpoint import load_checkpoint
    from torchparam.evaluate import load_best_policy

    out, s = keep_best_run
    d = np.load(out / "metrics.npz")
    score = d["eval_greedy_return"]  # [R, 3] (no success_return: by return): each run's earliest maximum
    assert s["best_step_per_run"] == [int(d["eval_step"][np.argmax(row)]) for row in score]
    assert 30 in s["best_step_per_run"] and 90 in s["best_step_per_run"]  # both cases below are exercised
    assert "best_greedy_success" not in s and len(set(score.ravel().tolist())) > 2  # the points do differ
    state = load_best_policy(out / "metrics.npz")
    assert {k.split(".")[0] for k in state} == {"q", "actor"} and all(v.shape[0] == 2 for v in state.values())
    # a best at the last point keeps the last policy, one before it another: run by run, against the weights
    # the checkpoint holds at the end (the scores could not say it: the native Platform's runs draw their
    # noise from one generator for as many sub-steps as the longest run needs, so a run's episodes depend on
    # the other runs' policies)
    last = load_checkpoint(out / "checkpoint.pt")["agent"]["learner"]
    learned = [k for k in state if not k.startswith("actor.pass_")]  # the passthrough is fixed
    for r, step in enumerate(s["best_step_per_run"]):
        same = [torch.equal(state[k][r], last[k][r]) for k in learned]
        assert all(same) if step == 90 else not any(same), (r, step)


@pytest.mark.slow  # two more trainings of the native Platform, a hop 143 sub-steps (about 70 s beside two trainings)
def test_a_run_stopped_and_resumed_keeps_the_same_best_policy(keep_best_run, tmp_path):
    from torchparam.evaluate import load_best_policy

    out, s = keep_best_run
    run_keep_best(tmp_path / "part", *KEEP_BEST, "steps=60")
    resumed = run_keep_best(tmp_path / "rest", f"resume={tmp_path / 'part'}", "steps=90")
    for key in ("best_step_per_run", "best_greedy_return_per_run", "final_greedy_return_per_run"):
        assert resumed[key] == s[key], key
    again, state = load_best_policy(tmp_path / "rest" / "metrics.npz"), load_best_policy(out / "metrics.npz")
    assert all(torch.equal(again[k], state[k]) for k in state)


def test_keep_best_with_the_papers_agent_fails_at_the_start_by_name(tmp_path):
    # on a task with episodes: the paper's task, which has none, is refused before for that (test_reliability.py)
    res = subprocess.run([sys.executable, "-m", "torchparam.run", "experiment=platform_fixed", "steps=20",
                          "evaluate.every=10", "evaluate.keep_best=true", f"hydra.run.dir={tmp_path}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "evaluate.keep_best keeps a deep agent's weights (agent=pdqn)" in res.stderr
    assert not (tmp_path / "metrics.npz").exists()
