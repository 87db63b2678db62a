# @package _global_
# What the Platform experiments share (platform_meta, platform_epsilon, platform_fixed; docs/PLATFORM.md):
# the Gymnasium adapter on torchparam/Platform-v0 with parameters on [-1, 1], and the deep actor-critic.
defaults:
  - override /env: gym

env:
  id: torchparam/Platform-v0
  rescale: true          # run, hop and leap parameters all on [-1, 1]
agent:
  gamma: 0.95
  alpha_q: 0.25          # with step=normalized: the fraction of each error corrected, as in a table
  alpha_critic: 0.25
  alpha_actor: 0.25
  hidden: [64]           # MLP Q-head, actor and critic, one per run
  activation: tanh
  step: normalized       # w += c dy/dw scaled so that the output moves by c (stable for MLPs)
  normalize: running     # running per-run standardisation of the observation
  theta_bound: tanh      # theta(s) squashed into each action's bounds
  actor_error: q         # the actor's step is scaled by the executed action's Q-learning error
runs: 5
steps: 40000
figure: false
