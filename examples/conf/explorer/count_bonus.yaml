# A custom explorer on Hydra's search path: python -m torchparam.run hydra.searchpath=[file://examples/conf] explorer=count_bonus
# (run from the checkout's top, so that `examples.custom_explorer` imports). The loop adds runs, num_actions, num_params.
_target_: examples.custom_explorer.CountBonus
beta: 8.0     # inverse temperature of the softmax
c: 0.5        # weight of the count bonus c / sqrt(1 + n_a)
sigma0: 25.0  # width of an untried action's parameters
