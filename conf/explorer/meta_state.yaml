# State-specific meta-learning (beyond the paper, after the authors' group's later work): r_bar, r_bbar and m per state for
# beta(s), per state-action for sigma(s, a). See docs/MULTISTATE.md. choice=epsilon (beyond the paper), as
# explorer=meta's: the action chosen epsilon-greedily, its parameters at sigma(s, a) of the chosen action.
# Defaults and what each key means: MetaStateExplorerConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run explorer=meta_state --cfg job` prints them composed.
defaults:
  - meta_state_schema
  - _self_

states: ${oc.select:env.contexts,16}   # memories: the task's contexts when it has them
