# SLURM sweeps through submitit (pip install hydra-submitit-launcher), one GPU per job.
# Use: hydra/launcher=slurm hydra.launcher.partition=YOURS --multirun
defaults:
  - submitit_slurm
timeout_min: 120
gpus_per_node: 1
tasks_per_node: 1
cpus_per_task: 8
mem_gb: 64
array_parallelism: 64
