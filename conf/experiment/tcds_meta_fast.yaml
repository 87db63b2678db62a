# @package _global_
# tcds_meta_fast: the authors' MATLAB code (Khamassi et al., IEEE TCDS 2018), meta-learning, fast averages; stored result 7.84 +- 1.46.
# 100 runs x 5000 steps, mean engagement over all steps. Reproduce: python -m torchparam.run experiment=tcds_meta_fast
defaults:
  - override /explorer: meta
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
  gamma: 0.94
  alpha_q: 0.4
  alpha_critic: 0.6
  alpha_actor: 0.4
  actor_rule: delta
  hidden: []
  theta_init: 0.0
explorer:
  reading: integrated
  long_average: r_bar
  tau1: 1.0
  tau2: 2.0
  mu: 0.3
  b0: 2.0
  slope: 1.0
  g: 100.0
  sigma_max: 20.0
  sigma_zero: 1.0
  noise: 0.0
