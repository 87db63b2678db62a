# @package _global_
# Platform (Masson et al. 2016) with the deep actor-critic and meta-learned exploration (docs/PLATFORM.md).
#   python examples/train_platform.py                     # learning curves against epsilon and fixed
#   python -m torchparam.run experiment=platform_meta     # one training run with the usual artifacts
defaults:
  - platform_base
  - override /explorer: meta

explorer:
  reading: integrated    # m follows the level of the reward: beta rises and sigma narrows as returns grow
  tau1: 10.0
  tau2: 50.0
  mu: 1.0
  b0: 5.0
  slope: 5.0
  g: 0.5
  sigma_max: 1.0         # widths in the rescaled units
  sigma_zero: 0.5
