# The paper's engagement task (Khamassi & Tzafestas 2016, sec. 3). Actions a1..a6.
defaults:
  - engagement_schema
  - _self_

reward: paper         # paper: 0.3 E' + 0.7 (E' - E); code: the authors' 0.3 (E'-5)/5 + 1.4 (E' - E)
params: continuous    # or grid (grid_points values in [low, high])
features: bias        # bias: constant 1 (tabular); tcds: the authors' [0 1 1 0 0]
switch_period: 1000   # the optimal tuple alternates every switch_period steps...
alternate:            # ...through these tuples (action as a1..a6 or a 0-based index)
  - {action: a2, param: -50.0}
  - {action: a6, param: 50.0}
schedule: null        # or explicit entries [{start: 0, action: a6, param: -20}, ...] (overrides alternate)
