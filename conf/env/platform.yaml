# The Platform domain (Masson, Ranchod & Konidaris 2016), batched on tensors (BatchedPlatform).
# On CPU, env=gym (R scalar PlatformEnv copies) is faster for small R; the batched form pays off on a GPU.
# Defaults and what each key means: PlatformEnvConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run env=platform --cfg job` prints them composed.
defaults:
  - platform_schema
  - _self_
