# The paper's meta-learning of beta and sigma (explorer=meta) reading each episode's return at its end
# (signal=episode, beyond the paper: tau1 = 3 and tau2 = 10 count episodes) with the direct reading
# m = mu (r_bar - r_bbar) (eq. 6), for episodic tasks whose reward comes at the end (Goal: -10 to +50).
# Widths for parameters on [-1, 1] (env.rescale=true): sigma in [0.1, 0.5] (0.5 the ceiling, 0.1 every explorer's floor), G(0) = 0.3, F = 20 m + 20,
# mu 0.5, set from the scale of Goal's returns and meta_state's sigma, not tuned. On Goal (docs/BENCHMARKS.md):
# 0.722 +- 0.030 at 75,000 steps (held-out seed 21000, 10 runs), 0.786 +- 0.032 at 300,000 (seeds 23000-25000,
# 10 runs; the earlier preset's epsilon-greedy, explorer=epsilon_ou_steps, 0.773 +- 0.049).
# A variant of explorer=meta (VARIANTS in torchparam/config.py): the same schema, seven values changed.
defaults:
  - meta_schema
  - _self_

signal: episode
reading: direct
mu: 0.5
b0: 20.0
slope: 20.0
sigma_max: 0.5
sigma_zero: 0.3
