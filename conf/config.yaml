# python -m torchparam.run [GROUP=OPTION] [KEY=VALUE ...]
# Groups: env/, agent/, explorer/, experiment/ (recipes, optional). See README.md.
defaults:
  - run_schema
  - env: engagement
  - agent: actor_critic
  - explorer: fixed
  - optional experiment: null
  - _self_

seed: 0          # one generator seeds every run
runs: 10         # R: independent runs advancing in lockstep on the run axis
steps: 4000      # T
device: cpu      # or cuda
progress: true   # tqdm bar (quiet when stderr is not a terminal)
flush_every: 1000  # write TensorBoard every N steps
figure: true     # figures/run.png and the TensorBoard figure
