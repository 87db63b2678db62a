# SLURM through submitit: an example to copy and adapt to your cluster (docs/SWEEPS.md).
#   python -m torchparam.run -m hydra/launcher=submitit_slurm_example seed=0,1,2,3 runs=250 \
#       hydra.launcher.partition=cpu hydra.launcher.account=my_lab
# Each job is one task of a SLURM job array: one process with `runs` runs on its run axis.
# The plugin's own `hydra/launcher=submitit_slurm` is the same with every field at its default.
defaults:
  - submitit_slurm

timeout_min: 120        # wall-clock limit of one job; 10 x 4000 steps take well under a minute on one core
cpus_per_task: 2        # torch's intra-op threads use them; one process per job
mem_gb: 4
nodes: 1
tasks_per_node: 1
gpus_per_node: null     # 1 with device=cuda (then large runs=..., e.g. 10000 runs in one job)
partition: null         # your cluster's partition, e.g. cpu
account: null           # your SLURM account, if the cluster needs one
array_parallelism: 64   # at most this many jobs of the array at once
max_num_timeout: 0      # no requeue after a timeout (a requeued job would start again from step 0)
setup: null             # shell lines run before python, e.g. ["source ~/venvs/torchparam/bin/activate"]
