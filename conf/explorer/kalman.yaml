# Kalman Q-learning (Figure 1C, the green curve of Figure 2): softmax over theta(a) + phi P_aa,
# per-action widths sigma_a = sigma_max / (1 + (sigma_max / sigma_zero - 1) exp(-nu P_aa)).
# Defaults and what each key means: KalmanExplorerConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run explorer=kalman --cfg job` prints them composed.
defaults:
  - kalman_schema
  - _self_
