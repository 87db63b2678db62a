"""agent=pdqn: the multi-pass P-DQN learner behind the loop's agent interface."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

import torchparam.run  # noqa: F401  (registers schemas and resolvers)
from torchparam.app import build_experiment
from torchparam.deep_agent import PDQNAgent
from torchparam.errors import ConfigError
from torchparam.explore import FixedExplorer

ROOT = Path(__file__).resolve().parents[1]


def platform_experiment(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=bench_platform", "runs=2", "steps=300", "progress=false",
                                           "agent.learning_starts=128", "agent.batch_size=32", *overrides])
    return build_experiment(cfg)


def test_it_steps_in_the_loop_and_learns_from_its_replay():
    exp = platform_experiment()
    before = [p.clone() for p in exp.agent.learner.q.parameters()]
    while exp.t < 200:
        exp.step()
    assert len(exp.agent.learner.replay) == 200 and exp.agent.learner.updates == 200 - 128 + 1
    assert any(not torch.equal(a, b) for a, b in zip(before, exp.agent.learner.q.parameters()))
    arrays = exp.recorder.arrays(exp.t)
    assert arrays["q"].shape == (2, 200, 3) and arrays["explore_epsilon"].shape == (2, 200)


def test_greedy_takes_the_best_action_with_the_actors_parameters():
    exp = platform_experiment()
    obs = exp.env.reset(torch.Generator().manual_seed(0))
    agent: PDQNAgent = exp.agent
    q, _, theta = agent._decide(obs)
    action = agent.greedy(obs)
    assert torch.equal(action.action, q.argmax(1))
    assert torch.equal(action.param, theta[torch.arange(2), action.action])
    ref = agent.learner.act(obs, explore=False)  # the learner's own greedy path: each action its own slots
    assert torch.equal(action.action, ref.action) and torch.equal(action.param, ref.param)


def test_its_state_dict_continues_the_learning_exactly():
    a = platform_experiment()
    while a.t < 150:
        a.step()
    b = platform_experiment()
    b.agent.load_state_dict(a.agent.state_dict())
    b.explorer.load_state_dict(a.explorer.state_dict())
    b.generator.set_state(a.generator.get_state())
    obs = a.env.reset(torch.Generator().manual_seed(5))
    for exp in (a, b):
        exp.obs = obs.clone()
        exp.env.reset(torch.Generator().manual_seed(5))
    for _ in range(20):
        a.step()
        b.step()
    la, lb = a.agent.learner, b.agent.learner
    assert (la.updates, la.calls) == (lb.updates, lb.calls) == (150 + 20 - 128 + 1,) * 2
    for pa, pb in zip(la.state_dict().values(), lb.state_dict().values()):
        if isinstance(pa, torch.Tensor):
            assert torch.equal(pa, pb)
    for opt in ("q_optimizer", "actor_optimizer"):
        sa, sb = getattr(la, opt).state_dict()["state"], getattr(lb, opt).state_dict()["state"]
        assert sa.keys() == sb.keys() and sa
        for key in sa:
            assert all(torch.equal(torch.as_tensor(sa[key][k]), torch.as_tensor(sb[key][k])) for k in sa[key])


def test_the_paper_explorers_drive_it_too():
    exp = platform_experiment("explorer=fixed", "explorer.sigma=0.2")
    assert isinstance(exp.explorer, FixedExplorer)
    while exp.t < 140:
        exp.step()
    assert exp.recorder.arrays(exp.t)["sigma"][:, -1].tolist() == pytest.approx([0.2, 0.2])


@pytest.mark.parametrize("override, message", [
    ("agent.replay_capacity=0", "agent.replay_capacity must be a positive integer, got 0"),
    ("agent.n_step=0", "agent.n_step must be a positive integer, got 0"),
    ("agent.optimizer=rmsprop", "agent.optimizer must be one of ['adam', 'sgd'], got 'rmsprop'"),
    ("agent.actor_hidden=[64,0]", "agent.actor_hidden[1] must be a positive integer, got 0"),
    ("agent.hidden=[0]", "agent.hidden[0] must be a positive integer, got 0"),
    ("agent.priority_beta=2", "agent.priority_beta must be a finite number in [0, 1], got 2"),
    ("agent.search_uniform=99", "agent.search_uniform: expected 0, or at most actor_search (0) with search_sigma set"),
    # the replay could never hold the 128 transitions of the first update: it ran without learning
    ("agent.replay_capacity=100", "agent.replay_capacity must be at least max(learning_starts, batch_size) = 128 "
                                  "(transitions stored before the first update), got 100"),
])
def test_a_refused_learner_setting_is_named_as_its_config_key(override, message):
    # the learner speaks of its keywords; through agent=pdqn they are agent.KEY on the command line
    with pytest.raises(ConfigError) as info:
        platform_experiment("agent.prioritized=true", "agent.actor_search=0", override)
    assert str(info.value).startswith(message), str(info.value)


def test_equal_observation_bounds_are_named_by_entry():
    """Equal bounds said 'obs_low < obs_high must be finite', a reason that did not apply."""
    with pytest.raises(ConfigError, match=r"^agent.obs_high must exceed obs_low in every entry, got obs_low\[8\] = "
                                          r"0.0 and obs_high\[8\] = 0.0$"):
        platform_experiment("agent.obs_low=[0,0,0,0,0,0,0,0,0]", "agent.obs_high=[1,1,1,1,1,1,1,1,0]")


def test_the_priority_exponents_are_checked_without_prioritized_replay_too():
    with pytest.raises(ConfigError, match=r"^agent.priority_beta must be a finite number in \[0, 1\], got 2"):
        platform_experiment("agent.prioritized=false", "agent.priority_beta=2")
    with pytest.raises(ConfigError, match=r"^agent.priority_alpha must be a finite number >= 0, got -1"):
        platform_experiment("agent.prioritized=false", "agent.priority_alpha=-1")


def test_a_learner_refusal_that_names_no_keyword_keeps_its_words():
    from torchparam.deep_agent import as_agent_key

    assert as_agent_key("runs must be a positive integer, got 0") == "runs must be a positive integer, got 0"
    assert as_agent_key("PDQNLearner needs a continuous ParamActionSpace") == (
        "PDQNLearner needs a continuous ParamActionSpace")
    assert as_agent_key("gamma must be a finite number in [0, 1], got 2") == (
        "agent.gamma must be a finite number in [0, 1], got 2")


def test_exploration_settings_belong_to_the_explorer():
    from torchparam.spaces import ParamActionSpace

    with pytest.raises(ConfigError, match=r"\['epsilon_final'\] are the explorer's settings"):
        PDQNAgent(1, 4, ParamActionSpace.uniform(2, 1, -1, 1), epsilon_final=0.1)


def test_the_preset_writes_final_greedy_scores(tmp_path):
    res = subprocess.run([sys.executable, "-m", "torchparam.run", "experiment=bench_platform", "runs=2", "steps=400",
                          "agent.learning_starts=128", "evaluate.every=200", "evaluate.final_episodes=20",
                          f"hydra.run.dir={tmp_path}"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["env_steps"] == 400 and len(s["final_greedy_return_per_run"]) == 2 and "final_greedy_success" in s


@pytest.mark.slow
def test_the_platform_preset_learns_from_scratch(tmp_path):
    """8,000 steps of 2 runs: greedy return >= 0.9 (the preset's 30,000 reach 0.95+, docs/BENCHMARKS.md)."""
    res = subprocess.run([sys.executable, "-m", "torchparam.run", "experiment=bench_platform", "runs=2", "seed=3",
                          "steps=8000", "evaluate.every=0", "evaluate.final_episodes=200", f"hydra.run.dir={tmp_path}"],
                         cwd=ROOT, capture_output=True, text=True, timeout=1800)
    assert res.returncode == 0, res.stderr
    assert json.loads((tmp_path / "summary.json").read_text())["final_greedy_return"] >= 0.9


def test_the_shared_mode_runs_in_the_loop_with_one_set_of_weights():
    exp = platform_experiment("agent.shared=true")
    for _ in range(300):
        exp.step()
    learner = exp.agent.learner
    assert learner.shared and learner.q.state_in.weight.shape[0] == 1 and learner.updates > 0
    assert exp.agent.greedy(torch.zeros(2, exp.env.obs_dim)).action.shape == (2,)


def test_the_goal_preset_with_mpdqn_prior_starts_from_the_hand_crafted_actor():
    from torchparam.learners.priors import mpdqn_goal

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=bench_goal", "runs=2", "steps=10", "progress=false",
                                           "agent.prior=mpdqn_goal", "explorer=epsilon_ou"])
    exp = build_experiment(cfg)
    weight, bias = mpdqn_goal(17, 4)
    actor = exp.agent.learner.actor
    assert torch.equal(actor.pass_weight[1], weight) and torch.equal(actor.pass_bias[0], bias)
    assert exp.explorer.epsilon_steps == 0  # MP-DQN's own schedule, in episodes
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=bench_platform", "runs=1", "agent.prior=mpdqn_goal"])
    with pytest.raises(ConfigError, match="agent.prior=mpdqn_goal needs 17 observation values and 4 parameters"):
        build_experiment(cfg)
    # on the task's own bounds the prior's 0.86 meant a leap of 0.86, not 400: a silently wrong start
    with pytest.raises(ConfigError, match=r"^agent.prior=mpdqn_platform is written for parameters on \[-1, 1\] "
                                          r"\(env.rescale=true\), got bounds \[\[0.0, 30.0\], \[0.0, 720.0\]"):
        platform_experiment("agent.prior=mpdqn_platform", "env.rescale=false")


def test_value_bounds_from_the_command_line_reach_the_learner():
    """``agent.value_bounds=[-1,1]`` (a Hydra list) becomes the learner's ``(low, high)``; null is none."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=bench_goal", "runs=1", "steps=10", "progress=false",
                                           "agent.value_bounds=[-1,1]"])
        plain = compose("config", overrides=["experiment=bench_goal", "runs=1", "steps=10", "progress=false"])
    assert build_experiment(cfg).agent.learner.value_bounds == (-1.0, 1.0)
    assert build_experiment(plain).agent.learner.value_bounds is None


def test_the_policy_state_is_the_greedy_policy_and_goes_back_exactly():
    exp = platform_experiment()
    while exp.t < 150:
        exp.step()
    agent, obs = exp.agent, torch.linspace(-1, 1, 2 * exp.env.obs_dim).reshape(2, -1)
    kept, before = agent.policy_state(), agent.greedy(obs)
    assert {k.split(".")[0] for k in kept} == {"q", "actor"} and all(v.shape[0] == 2 for v in kept.values())
    with torch.no_grad():
        for p in agent.learner.actor.parameters():
            p.add_(1.0)
        agent.learner.q.out.bias.add_(torch.tensor([0.0, 5.0, -5.0]))  # the Q-head moved too
    assert not torch.equal(agent.greedy(obs).param, before.param)
    agent.load_policy_state(kept)
    after = agent.greedy(obs)
    assert torch.equal(after.action, before.action) and torch.equal(after.param, before.param)
    assert all(torch.equal(v, kept[k]) for k, v in agent.policy_state().items())  # every weight back, Q's too
    live = agent.learner.q.out.weight.detach().clone()
    kept["q.out.weight"].add_(1.0)  # a copy: changing it leaves the agent alone
    assert torch.equal(agent.learner.q.out.weight, live)
    with pytest.raises(ConfigError, match=r"policy state: q.out.bias must be a tensor of shape \[2, 3\], got \[1, 3\]"):
        agent.load_policy_state({**kept, "q.out.bias": torch.zeros(1, 3)})
    with pytest.raises(ConfigError, match=r"\['q.extra'\] are not weights of this agent"):
        agent.load_policy_state({**kept, "q.extra": torch.zeros(1)})


def test_the_logged_td_error_is_in_the_learners_units():
    """With ``agent.reward_scale`` Q learns r * scale; the logged delta is r * scale + gamma max Q' - Q(s, a)."""
    exp = platform_experiment("agent.reward_scale=0.5", "agent.learning_starts=1000")  # no update: nets stay put
    agent, lr = exp.agent, exp.agent.learner
    obs = exp.env.reset(torch.Generator().manual_seed(0))
    next_obs = obs.flip(0)
    decision, theta = agent.act(obs, exp.explorer, torch.Generator().manual_seed(1))
    q, _, _ = agent._decide(obs)
    q_next, _, _ = agent._decide(next_obs)
    reward, terminated = torch.tensor([2.0, -4.0]), torch.tensor([False, True])
    expected = [0.5 * 2.0 + 0.9 * q_next[0].max().item() - q[0, decision.action.action[0]].item(),
                0.5 * -4.0 - q[1, decision.action.action[1]].item()]
    update = agent.update(obs, decision.action, reward, next_obs, terminated, theta=theta)
    assert lr.gamma == 0.9 and lr.updates == 0
    assert update.td_error.tolist() == pytest.approx(expected, abs=1e-5)
