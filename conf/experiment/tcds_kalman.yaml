# @package _global_
# tcds_kalman: the authors' MATLAB code (Khamassi et al., IEEE TCDS 2018), Kalman Q-learning; stored result 4.04 +- 0.73.
# 100 runs x 5000 steps, mean engagement over all steps. Reproduce: python -m torchparam.run experiment=tcds_kalman
defaults:
  - override /explorer: kalman
  - _self_

runs: 100
steps: 5000
env:
  reward: code          # 0.3 (E' - 5) / 5 + 0.7 * 2 (E' - E)
  params: grid          # the 41-point grid -100, -95, ..., 100
  features: tcds        # the constant feature vector [0 1 1 0 0]: every effective rate is twice the nominal one
  switch_period: 1000   # 5 blocks x 1000 steps
  alternate:
    - {action: a6, param: -50.0}
    - {action: a2, param: 50.0}
  schedule: null
agent:
  gamma: 0.93
  alpha_q: 0.4
  alpha_critic: 0.5
  alpha_actor: 0.2
  actor_rule: delta
  hidden: []
  theta_init: 0.0
explorer:
  beta: 50.0
  phi: 7.0
  nu: 650.0
  sigma_max: 20.0
  sigma_zero: 1.0
  eta: 0.005
  kappa: 0.01
  var_obs: 0.07
  noise: multiplicative
  weights: code
