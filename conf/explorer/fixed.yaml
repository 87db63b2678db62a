# Constant exploration (no active exploration): Figures 1A, 1B; sigma 19 in Figure 2.
defaults:
  - fixed_schema
  - _self_

beta: 4.0
sigma: 19.0   # the Figure 2 baseline, "obtained through parameter optimization"; Figures 1A and 1B set 20 and 10
