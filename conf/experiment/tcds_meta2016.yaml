# @package _global_
# tcds_meta2016: the authors' MATLAB code (Khamassi et al., IEEE TCDS 2018), meta-learning with the 2016 optimum; stored result 8.35 +- 0.48. The offset b0 = 5 is inferred
# (not confirmed): with the code's b0 = 2 these parameters collapse (mean engagement 0.82 over 100 runs).
# 100 runs x 5000 steps, mean engagement over all steps. Reproduce: python -m torchparam.run experiment=tcds_meta2016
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
  gamma: 0.95
  alpha_q: 0.4
  alpha_critic: 0.5
  alpha_actor: 0.3
  actor_rule: delta
  hidden: []
  theta_init: 0.0
explorer:
  reading: integrated
  long_average: r_bar
  tau1: 10.0
  tau2: 50.0
  mu: 0.2
  b0: 5.0
  slope: 1.0
  g: 100.0
  sigma_max: 20.0
  sigma_zero: 1.0
  noise: 0.0
