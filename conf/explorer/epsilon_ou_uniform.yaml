# MP-DQN's exploration with more of it on the parameters: uniform parameters on random (epsilon)
# choices, as Hausknecht & Stone's epsilon-greedy, and OU noise of 0.1 in [-1, 1] units (MP-DQN: 1e-4).
# A variant of explorer=epsilon_ou (VARIANTS in torchparam/config.py): the same schema, two values changed.
defaults:
  - epsilon_ou_schema
  - _self_

random_params: true
ou_sigma: 0.1
