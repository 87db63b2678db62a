# Constant exploration (no active exploration): Figures 1A, 1B; sigma 19 in Figure 2.
defaults:
  - fixed_schema
  - _self_

beta: 4.0
sigma: 20.0
