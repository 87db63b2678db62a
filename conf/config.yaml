# python -m torchparam.run [GROUP=OPTION] [KEY=VALUE ...]
# Groups: env/, agent/, explorer/, experiment/ (recipes, optional). See README.md.
defaults:
  - run_schema
  - env: engagement
  - agent: actor_critic
  - explorer: fixed
  - _self_
  - optional experiment: null   # last, so a recipe can set the top-level keys below too

seed: 0          # one generator seeds every run
runs: 10         # R: independent runs advancing in lockstep on the run axis
steps: 4000      # T
device: cpu      # or cuda
progress: true   # a tqdm bar; when stderr is not a terminal, a log line (stdout, run.log) every minute
flush_every: 1000  # write TensorBoard every N steps
figure: true     # figures/run.png and the TensorBoard figure
checkpoint: true       # write checkpoint.pt at the end, on interrupt and on failure
checkpoint_every: 0    # and every N steps (0: only then); TensorBoard is then flushed at checkpoints
resume: null           # RUN_DIR: continue that run, in that directory, up to `steps`
threads: 1             # torch CPU threads (0: torch's default); one is fastest for the step loop's small ops
compile: 0             # k > 0: torch.compile k steps per call (pays for few runs; compiles ~1 min; must divide flush_every and checkpoint_every)
flush_denormal: true   # subnormal floats read as 0 on the CPU (process-wide, like threads): 1.2-1.3x for meta at R >= 1000
check_finite: true     # stop at the first NaN/inf in Q, theta, V, reward or explorer state
metrics:               # what metrics.npz keeps
  keep: all            # all: every run, [R, T]; mean: per-step means (and quantiles) over runs, [1, T], for large R
  quantiles: [0.1, 0.5, 0.9]   # keep=mean: the quantiles over runs kept per step (x_q10, x_q50, x_q90) ...
  quantiles_of: [engagement, reward, episode_return]   # ... of these quantities (each costs a sort per step)
  drop: []             # per-run quantities not kept at all, e.g. [theta, prob, q, ktd_q, ktd_cov_diag, ktd_sigma]
  compress: false      # zlib-compress metrics.npz (smaller, several times slower to write); numpy reads both
  store: auto          # memory, disk (trajectories spooled to RUN_DIR/.metrics.spool while running), auto: disk above 1 GiB
dashboard:
  points: 1000         # per-step means written to TensorBoard at most this many steps per tag (0: every step)
sweep: {agent: {}, explorer: {}}   # e.g. +sweep.explorer.sigma=[5,10,19]: a grid on the run axis, `runs` runs per combination

hydra:
  run:
    dir: ${tp_run_dir:${resume},outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}}
  output_subdir: ${tp_output_subdir:${resume}}
