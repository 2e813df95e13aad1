# @package hydra.launcher
# Slurm via submitit (extra `cluster` = hydra-submitit-launcher).  Use: hydra/launcher=ladder_slurm
# One GPU per job; raise timeout_min for big ladders.  Set partition/account on the command line:
#   python -m ladder -m hydra/launcher=ladder_slurm hydra.launcher.partition=gpu step=13 ...
defaults:
  - submitit_slurm

timeout_min: 120
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 64
nodes: 1
partition: null
array_parallelism: 32
setup:
  - export XLA_PYTHON_CLIENT_PREALLOCATE=false
