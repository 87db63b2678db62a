# The paper's engagement task (Khamassi & Tzafestas 2016, sec. 3). Actions a1..a6.
# Defaults and what each key means: EngagementEnvConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run env=engagement --cfg job` prints them composed.
defaults:
  - engagement_schema
  - _self_
