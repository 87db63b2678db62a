# The Platform domain (Masson, Ranchod & Konidaris 2016), batched on tensors (BatchedPlatform).
# On CPU, env=gym (R scalar PlatformEnv copies) is faster for small R; the batched form pays off on a GPU.
defaults:
  - platform_schema
  - _self_

max_steps: 200   # macro steps before truncation
noise: true      # the reference's noise; false: deterministic dynamics
rescale: true    # run, hop and leap parameters all on [-1, 1] (mapped to [0, 30], [0, 720], [0, 430])
