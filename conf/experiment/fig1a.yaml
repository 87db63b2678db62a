# @package _global_
# Figure 1A (Khamassi & Tzafestas 2016): no active exploration, fixed sigma = 20 and beta = 4.
# (a6, -20) for steps 0-199, then (a2, -20) until step 600. Paper: both tuples are learned, yet
# engagement stays below 7.5 throughout. python -m torchparam.run experiment=fig1a
defaults:
  - override /explorer: fixed
  - _self_

runs: 10
steps: 600
env:
  schedule:
    - {start: 0, action: a6, param: -20.0}
    - {start: 200, action: a2, param: -20.0}
explorer:
  beta: 4.0
  sigma: 20.0
