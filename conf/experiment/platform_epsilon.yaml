# @package _global_
# Platform with the deep actor-critic and annealed parameterized epsilon-greedy (Hausknecht & Stone 2016).
defaults:
  - platform_base
  - override /explorer: epsilon

explorer:
  eps_start: 1.0
  eps_end: 0.05
  anneal_steps: 10000
  mode: greedy
  sigma: 0.1             # exploiting parameters drawn from N(theta, 0.1^2), so the actor also learns then
