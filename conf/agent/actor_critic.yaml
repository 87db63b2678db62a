# Q-learning over discrete actions + CACLA-style actor-critic on the parameters.
defaults:
  - actor_critic_schema
  - _self_

gamma: 0.9
alpha_q: 0.1
alpha_critic: 0.1
alpha_actor: 0.1
actor_rule: delta   # delta: every step, scaled by delta (the paper); cacla: only when delta > 0
hidden: []          # [] = linear (tabular) nets; e.g. [64, 64] for an MLP
theta_init: 0.0     # a number, or uniform (within the action bounds)
