# Any Gymnasium environment whose action space is Tuple(Discrete(K), Tuple(Box, ...)), Tuple(Discrete(K), Box)
# or OneOf((Box, ...)), as R copies (Gymnasium's vector API, same-step autoreset). See docs/PLATFORM.md.
#   python -m torchparam.run env=gym env.id=torchparam/Platform-v0 env.rescale=true
# Defaults and what each key means: GymEnvConfig in torchparam/config.py (the one place they are
# written); `python -m torchparam.run env=gym --cfg job` prints them composed.
defaults:
  - gym_schema
  - _self_
