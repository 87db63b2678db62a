# @package _global_
# Optuna search of the fixed explorer's sigma and beta on the Figure-2 task, maximising the mean
# engagement over runs and steps (the paper's sigma = 19 came from such a search). See docs/SWEEPS.md.
#
#   python -m torchparam.run -m experiment=tune_fixed_sigma                      # 30 trials x 10 runs x 4000 steps
#   python -m torchparam.run -m experiment=tune_fixed_sigma hydra.sweeper.n_trials=4 runs=2 steps=200
#   python -m torchparam.report multirun/tune_fixed_sigma/DATE_TIME --sort mean  # the study's table
#
# Without -m this file runs one job with the defaults below (no search).
defaults:
  - override /explorer: fixed
  - override /hydra/sweeper: optuna      # needs hydra-optuna-sweeper (pip install -e ".[dev]")
  - override /hydra/sweeper/sampler: tpe

env:                  # the Figure-2 task: (a2, -50) and (a6, 50) alternating every 1000 steps
  switch_period: 1000
  alternate:
    - {action: a2, param: -50.0}
    - {action: a6, param: 50.0}
  schedule: null
steps: 4000
runs: 10              # every trial: 10 runs on the run axis, the same seed (common random numbers)
seed: 0
figure: false
progress: false

hydra:
  sweep:
    dir: multirun/tune_fixed_sigma/${now:%Y-%m-%d_%H-%M-%S}
  sweeper:
    direction: maximize         # main() returns the run's mean engagement
    study_name: tune_fixed_sigma
    n_trials: 30
    n_jobs: 1                   # trials per batch handed to the launcher (e.g. 4 with hydra/launcher=joblib)
    max_failure_rate: 1.0       # a failed trial is recorded as failed; it never stops the study
    sampler:
      seed: 0
      n_startup_trials: 10
    params:
      explorer.sigma: interval(1.0, 40.0)
      explorer.beta: tag(log, interval(0.5, 50.0))
