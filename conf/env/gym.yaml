# Any Gymnasium environment whose action space is Tuple(Discrete(K), Tuple(Box, ...)), Tuple(Discrete(K), Box)
# or OneOf((Box, ...)), as R copies (Gymnasium's vector API, same-step autoreset). See docs/PLATFORM.md.
#   python -m torchparam.run env=gym env.id=torchparam/Platform-v0 env.rescale=true
defaults:
  - gym_schema
  - _self_

id: torchparam/Platform-v0   # the registered id (gymnasium.make)
make_kwargs: {}              # keyword arguments for gymnasium.make
max_episode_steps: null      # a time limit to add (null: the registered one)
vectorization: sync          # sync (one process) or async (a process per copy)
seed: null                   # copy i is reset with seed + i; null: drawn from the run's seed
rescale: false               # expose every parameter on [-1, 1] (mapped affinely to its Box)
