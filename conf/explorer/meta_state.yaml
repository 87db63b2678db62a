# State-specific meta-learning (beyond the paper, ALGORITHMS.md sec. 3): r_bar, r_bbar and m per state for
# beta(s), per state-action for sigma(s, a). See docs/MULTISTATE.md.
defaults:
  - meta_state_schema
  - _self_

states: ${oc.select:env.contexts,16}   # memories: the task's contexts when it has them
state_id: auto          # auto (onehot, else table), onehot, hash (quantised obs hashed mod states), table (learned ids)
resolution: 0.001       # quantisation step of hash and table
sigma_per_action: true  # sigma(s, a) from per state-action averages (false: sigma(s))
reading: direct
tau1: 10.0
tau2: 50.0
mu: 0.2
b0: 5.0
slope: 1.0
g: 100.0
sigma_max: 20.0
sigma_zero: 1.0
long_average: r_bar
