# Meta-learning of beta and sigma (Figure 1D, the red curve of Figure 2), Khamassi & Tzafestas 2016:
# r_bar += (r - r_bar)/tau1; r_bbar += (r_bar - r_bbar)/tau2; beta = max(0, slope m + b0);
# sigma = sigma_max / (1 + (sigma_max/sigma_zero - 1) exp(g m)), floored at 0.1.
#
# Default: the INTEGRATED reading (the authors' code, m += mu (r_bar - r_bbar)), chosen by the
# search of examples/meta_search.py (settings x seeds on the run axis, difficult task, default agent).
# With the paper's reward (never negative) the integrator follows the level of the reward,
# m = mu (tau2 - 1) r_bbar >= 0, so G(0) must sit near the ceiling: sigma_zero 19.8 makes sigma
# wide (~20) only while the engagement has collapsed and ~0.1 once it is high (the code's
# sigma_zero 1 can never exceed 1 here: engagement stays near 0). Over 100 seeds x 4000 steps
# this setting passes the design card's check in 10 of 10 groups of 10 runs, mean engagement
# 7.42 +- 1.52 (docs/REPRODUCTION.md), about 9.1-9.7 over the last 200 steps of each phase. The best direct reading
# (the paper's eq. 6, m = mu (r_bar - r_bbar): tau1 1, tau2 400, mu 1, b0 10, g 100, sigma_zero 19,
# long_average r) also passes but holds less: 7.3 +- 1.2 over 40 seeds.
# signal=episode (beyond the paper) reads each episode's return at its end instead of every reward:
# tau1 and tau2 then count episodes, for tasks like Goal whose rewards come at the end.
# choice=epsilon (beyond the paper) chooses the discrete action epsilon-greedily as MP-DQN does (epsilon
# from epsilon_initial to epsilon_final over epsilon_episodes episodes per run; random_params: uniform
# parameters on the random choices) and meta-learns sigma only; the default, choice=softmax, is the paper's.
# Defaults and what each key means: MetaExplorerConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run explorer=meta --cfg job` prints them composed.
defaults:
  - meta_schema
  - _self_
