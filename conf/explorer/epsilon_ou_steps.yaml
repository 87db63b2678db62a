# MP-DQN's exploration for tasks whose early episodes last one step (Goal): epsilon falls from 1 to 0.05
# over each run's first 100,000 *steps* (MP-DQN: 1000 episodes, which Goal's one-step episodes end
# after about 1000 steps), uniform parameters on random choices and OU noise of 0.1 in [-1, 1] units.
# A variant of explorer=epsilon_ou (VARIANTS in torchparam/config.py): the same schema, four values changed.
defaults:
  - epsilon_ou_schema
  - _self_

random_params: true
ou_sigma: 0.1
epsilon_steps: 100000
epsilon_final: 0.05
