# @package _global_
# The library's best agent on Platform: multi-pass P-DQN with MP-DQN's settings, learned from scratch,
# R seeds in lockstep; MP-DQN's epsilon-greedy with uniform parameters on random choices and OU noise
# of 0.1 (explorer=epsilon_ou_uniform; MP-DQN's own, explorer=epsilon_ou, leaves parameter exploration
# to the actor's drift). Any explorer=... replaces it (fixed, meta, meta_state, ...). At the end every
# run plays 1000 greedy episodes on its own evaluation copy (summary.json: final_greedy_return,
# final_greedy_success). docs/BENCHMARKS.md.
#   python -m torchparam.run experiment=bench_platform runs=3 seed=0
defaults:
  - override /env: gym
  - override /agent: pdqn
  - override /explorer: epsilon_ou_uniform

env:
  id: torchparam/Platform-v0
  rescale: true      # parameters on [-1, 1]
  scale_obs: true    # observations on [-1, 1]
runs: 3
steps: 30000         # per run, warm-up included (the budget of the benchmark is 200,000)
flush_every: 1000
figure: false        # the Figure-1 picture is the engagement task's
evaluate:
  every: 5000
  episodes: 50
  final_episodes: 1000
  success_return: 0.999   # an episode that reaches the end of the course returns 1
