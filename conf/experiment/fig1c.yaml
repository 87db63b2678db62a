# @package _global_
# Figure 1C: Kalman Q-learning; (a2, -20) and (a6, +20) alternate every 400 steps.
# Paper: parameters found quickly; the covariance diagonal falls nearly monotonically; in the long
# run a2 and a6 are chosen about 50/50 and engagement declines. python -m torchparam.run experiment=fig1c
defaults:
  - override /explorer: kalman
  - _self_

runs: 10
steps: 4000
env:
  switch_period: 400
  alternate:
    - {action: a2, param: -20.0}
    - {action: a6, param: 20.0}
