# S contexts (people facing the robot), each with its own engagement and schedule of optimal tuples
# (the multi-state engagement task; docs/MULTISTATE.md). Actions a1..a6, one parameter in [-100, 100].
defaults:
  - multi_context_schema
  - _self_

contexts: 3             # S
observation: onehot     # onehot: [R, S] one-hot; features: a fixed random vector of feature_dim per context
feature_dim: 8
feature_seed: 0
feature_noise: 0.0      # N(0, feature_noise^2) added to the features at every step
context_mode: cycle     # cycle: context (t // context_period) mod S; random: a change with probability context_prob
context_period: 50
context_prob: 0.02
switch_period: 1000     # each context's optimal tuple changes every switch_period steps...
stagger: true           # ...shifted by s * switch_period / S for context s
alternate: null         # per context, a list of {action, param} tuples; null: two drawn per context (schedule_seed)
schedule_seed: 0
reward: paper           # paper or code (as env=engagement)
