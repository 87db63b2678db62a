# Multi-pass P-DQN (Bester, James & Konidaris 2019) behind the loop: agent=pdqn, exploring through any explorer.
# Defaults and what each key means: PDQNAgentConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run agent=pdqn --cfg job` prints them composed.
defaults:
  - pdqn_schema
  - _self_
