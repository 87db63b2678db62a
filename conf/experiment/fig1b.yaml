# @package _global_
# Figure 1B: fixed sigma = 10 and beta = 4. (a6, -20) for steps 0-399, then (a6, +20) until 600.
# Paper: engagement close to 10 before step 400; after the switch the new parameter is not found.
# python -m torchparam.run experiment=fig1b
defaults:
  - override /explorer: fixed
  - _self_

runs: 10
steps: 600
env:
  schedule:
    - {start: 0, action: a6, param: -20.0}
    - {start: 400, action: a6, param: 20.0}
explorer:
  beta: 4.0
  sigma: 10.0
