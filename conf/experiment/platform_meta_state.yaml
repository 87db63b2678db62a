# @package _global_
# Platform with state-specific meta exploration (explorer=meta_state, docs/MULTISTATE.md): averages and
# meta-parameters per hashed cell of the observation (cells of 0.2 in the scaled features, 64 memories).
defaults:
  - platform_base
  - override /explorer: meta_state

explorer:
  states: 64
  state_id: hash
  resolution: 0.2
  sigma_per_action: true
  reading: integrated
  tau1: 10.0
  tau2: 50.0
  mu: 1.0
  b0: 5.0
  slope: 5.0
  g: 0.5
  sigma_max: 1.0
  sigma_zero: 0.5
