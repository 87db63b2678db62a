# Parameterized epsilon-greedy (Hausknecht & Stone 2016): with probability epsilon a uniform action
# with uniform parameters; otherwise exploit. Epsilon falls linearly from eps_start to eps_end.
# Defaults and what each key means: EpsilonExplorerConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run explorer=epsilon --cfg job` prints them composed.
defaults:
  - epsilon_schema
  - _self_
