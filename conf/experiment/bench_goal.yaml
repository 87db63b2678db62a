# @package _global_
# The library's best agent on Robot Soccer Goal: multi-pass P-DQN with MP-DQN's Goal settings, explored by
# the paper's meta-learning reading episode returns (explorer=meta_episode)
# (cycraig/MP-DQN run_goal_pdqn.py: gamma 0.95, replay 20,000, learning from 128 transitions, Q lr 1e-3,
# clip 1, 256 hidden units, rewards / 50, the 17 scaled features), learned from scratch, with an actor
# learning rate 10x MP-DQN's, the actor's search among 16 draws around its parameters (weighted 10), TD3's target
# smoothing and prioritized replay; at the end every run
# plays 1000 greedy episodes (final_greedy_success: the fraction that score). docs/BENCHMARKS.md. MP-DQN's
# published protocol (hand-crafted starting actor, its own exploration, its actor learning rate, no search,
# no smoothing, uniform replay):
#   python -m torchparam.run experiment=bench_goal agent.prior=mpdqn_goal explorer=epsilon_ou agent.lr_actor=0.00001 agent.actor_search=0 agent.target_noise=0 agent.target_noise_final=null agent.prioritized=false
# The preset itself, 3 runs of seed 0:
#   python -m torchparam.run experiment=bench_goal runs=3 seed=0
defaults:
  - override /env: gym
  - override /agent: pdqn
  - override /explorer: meta_episode   # the paper's meta-learning of beta and sigma on episode returns:
                                       # ten runs (seeds 23000-25000), 300,000 steps, 0.786 +- 0.032 against
                                       # 0.773 +- 0.049 for epsilon-greedy (explorer=epsilon_ou_steps, the
                                       # explorer of the earlier preset: seeds 14000-19000), level at the end with a smaller
                                       # spread, ahead early (10 paired runs of seed 21000 at 25,000 steps:
                                       # 0.559 against 0.268); docs/BENCHMARKS.md

env:
  id: torchparam/Goal-v0
  make_kwargs: {scale: true, extra_features: true}   # MP-DQN's observation: 17 values on [-1, 1]
  rescale: true      # parameters on [-1, 1]
agent:
  hidden: [256]
  actor_hidden: [256]
  gamma: 0.95
  replay_capacity: 20000
  learning_starts: 128
  lr_actor: 0.0001   # MP-DQN's 1e-5 fine-tunes its hand-crafted actor; from scratch the actor must move far
                     # (seed 0, 3 runs, ~200,000 steps: success 0.275 with 1e-4 against 0.114 with 1e-5)
  actor_search: 16   # the gradient alone stops on the shot nearest the keeper (docs/BENCHMARKS.md); seed 0,
                     # 3 runs, 100,000 steps: success 0.566 with it, against 0.275 at 205,800 steps without
  search_sigma: 0.3  # the draws around the actor's parameters, not uniform: tuning seeds 1000, 0, 4000, 75,000 steps,
                     # success 0.645, 0.369, 0.536 with it against 0.477, 0.407, 0.193 (docs/BENCHMARKS.md)
  search_weight: 10  # the search's direction x 10 (about 1 / sigma^2: on a par with the gradient's)
  target_noise: 0.2  # TD3's target smoothing, which keeps the stronger search from chasing Q's overestimates:
                     # tuning seeds 1000, 0, 4000, 75,000 steps, success 0.730, 0.675, 0.631 against 0.645, 0.369,
                     # 0.536; ten held-out runs (seeds 6000-9000), 300,000 steps, 0.741 +- 0.076, no decay
                     # (docs/BENCHMARKS.md)
  target_noise_final: 0.05       # and narrowed to 0.05 over the first 200,000 updates (one a step after the
  target_noise_updates: 200000   # first 128): ten held-out runs (seeds 14000-19000), 300,000 steps, 0.773 +- 0.049
                                 # against 0.741 +- 0.076 for the ten without (docs/BENCHMARKS.md); the evidence
                                 # of these two keys was gathered with explorer=epsilon_ou_steps
  prioritized: true  # the few early goals are replayed more; seed 1000, 3 runs, same seed with and without:
                     # greedy return at 75,000 steps 23.2, 11.1, 27.5 with it, -7.8, -8.1, -1.0 without (docs/BENCHMARKS.md)
  tau_q: 0.1
  tau_actor: 0.001
  clip_grad: 1.0
  reward_scale: 0.02
runs: 3
steps: 300000        # per run, the benchmark's budget
flush_every: 5000
figure: false
evaluate:
  every: 25000
  episodes: 50
  final_episodes: 1000
  success_return: 50   # a goal pays +50
