# S contexts (people facing the robot), each with its own engagement and schedule of optimal tuples
# (the multi-state engagement task; docs/MULTISTATE.md). Actions a1..a6, one parameter in [-100, 100].
# Defaults and what each key means: MultiContextEnvConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run env=multi_context --cfg job` prints them composed.
defaults:
  - multi_context_schema
  - _self_
