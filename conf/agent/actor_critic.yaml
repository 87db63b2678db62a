# Q-learning over discrete actions + CACLA-style actor-critic on the parameters.
# Defaults and what each key means: ActorCriticConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run agent=actor_critic --cfg job` prints them composed.
defaults:
  - actor_critic_schema
  - _self_

# Defaults from the search of examples/meta_search.py on the difficult task (paper reward): with
# gamma 0.9 and rates 0.1 no explorer holds the engagement (fixed sigma 19: 2.0; meta: collapse).
# Deep networks (e.g. hidden: [64, 64]) for multi-state tasks: docs/PLATFORM.md.
