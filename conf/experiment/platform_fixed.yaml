# @package _global_
# Platform with the deep actor-critic and constant exploration (softmax beta, Gaussian sigma).
defaults:
  - platform_base
  - override /explorer: fixed

explorer:
  beta: 20.0
  sigma: 0.2
