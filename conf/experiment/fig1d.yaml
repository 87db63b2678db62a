# @package _global_
# Figure 1D: meta-learning of beta and sigma on the difficult task: (a2, -50) and (a6, +50)
# alternate every 1000 steps. Paper: after each switch beta drops and sigma rises for a short
# while, then engagement re-converges near 10. python -m torchparam.run experiment=fig1d
defaults:
  - override /explorer: meta
  - _self_

runs: 10
steps: 4000
env:
  switch_period: 1000
  alternate:
    - {action: a2, param: -50.0}
    - {action: a6, param: 50.0}
