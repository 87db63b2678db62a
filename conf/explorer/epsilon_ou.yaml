# MP-DQN's exploration: epsilon-greedy annealed per episode, Ornstein-Uhlenbeck noise on the parameters.
# Defaults and what each key means: EpsilonOUExplorerConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run explorer=epsilon_ou --cfg job` prints them composed.
defaults:
  - epsilon_ou_schema
  - _self_
