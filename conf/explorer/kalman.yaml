# Kalman Q-learning (Figure 1C, the green curve of Figure 2): softmax over theta(a) + phi P_aa,
# per-action widths sigma_a = sigma_max / (1 + (sigma_max / sigma_zero - 1) exp(-nu P_aa)).
defaults:
  - kalman_schema
  - _self_

gamma: ${agent.gamma}   # the filter's discount follows the agent's
beta: 50.0              # inverse temperature of the bonus softmax (the authors' tcds_kalman value)
phi: 7.0                # weight of the variance bonus (the authors: 7 to 10)
nu: 650.0               # gain of the width sigmoid (the authors' value)
sigma_max: 20.0         # ceiling of the width
sigma_zero: 1.0         # width at P_aa = 0
eta: 0.005              # evolution noise, P += eta P at every decision
var_obs: 0.07           # observation noise variance
kappa: 0.01             # unscented-transform spread
noise: multiplicative   # or additive (P += eta I)
weights: code           # the authors' sigma-point weights; textbook sums to one
on_failure: raise       # a covariance that loses positive definiteness: raise, or repair (jitter)
states: 1               # 1: single-state task; S: one-hot observations of length S (S * K values)
