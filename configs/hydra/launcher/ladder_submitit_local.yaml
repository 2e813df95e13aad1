# @package hydra.launcher
# Local processes via submitit (extra `cluster`).  `hydra/launcher=submitit_local` works too; this
# one only sets sensible CPU defaults.  Use: hydra/launcher=ladder_submitit_local
# On a host with GPUs the ladder gives each job one of them (job number mod #GPUs, a free one first:
# ladder.cluster) and turns XLA preallocation off; gpus_per_node stays 0 (submitit would hand every job
# the same devices).
defaults:
  - submitit_local

timeout_min: 60
cpus_per_task: 1
gpus_per_node: 0
tasks_per_node: 1
nodes: 1
