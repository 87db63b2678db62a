# @package _global_
# Figure 2: 10 simulations of each model on the difficult task of Figure 1D; the fixed model uses
# sigma = 19 (the explorer's default). Run all three models and compare them:
#   python -m torchparam.run -m experiment=fig2
#   python -m torchparam.report multirun/DATE/TIME
runs: 10
steps: 4000
env:
  switch_period: 1000
  alternate:
    - {action: a2, param: -50.0}
    - {action: a6, param: 50.0}
hydra:
  sweeper:
    params:
      explorer: fixed,meta,kalman
