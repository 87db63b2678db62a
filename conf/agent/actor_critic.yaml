# Q-learning over discrete actions + CACLA-style actor-critic on the parameters.
defaults:
  - actor_critic_schema
  - _self_

# Defaults from the search of examples/meta_search.py on the difficult task (paper reward): with
# gamma 0.9 and rates 0.1 no explorer holds the engagement (fixed sigma 19: 2.0; meta: collapse).
gamma: 0.7
alpha_q: 0.6
alpha_critic: 0.6
alpha_actor: 0.6
actor_rule: delta   # delta: every step, scaled by delta (the paper); cacla: only when delta > 0
hidden: []          # [] = linear (tabular) nets; e.g. [64, 64] for an MLP
theta_init: 0.0     # a number, or uniform (within the action bounds)
# deep networks (e.g. hidden: [64, 64]) for multi-state tasks, docs/PLATFORM.md:
init: uniform        # uniform, normal, orthogonal
out_init_scale: 0.0  # 0: every net starts at its offset
normalize: none      # running: standardise observations with running per-run statistics
step: plain          # normalized: each step moves the output by alpha * error (stable for MLPs)
theta_bound: none    # tanh: squash theta(s) into each action's bounds
actor_error: td      # q: scale the actor's step by the executed action's Q-learning error
