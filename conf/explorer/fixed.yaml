# Constant exploration (no active exploration): Figures 1A, 1B; sigma 19 in Figure 2.
# Defaults and what each key means: FixedExplorerConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run explorer=fixed --cfg job` prints them composed.
defaults:
  - fixed_schema
  - _self_
