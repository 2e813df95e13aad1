# @package hydra.launcher
# Ray launcher (extra `ray`: hydra-ray-launcher 1.2.2 + ray[default] 2.61.0, tested on Python 3.12).
# Each job is one Ray task with one CPU and, when this (the launching) host has NVIDIA GPUs, one GPU
# (num_gpus: ${ladder_gpus_per_job:} is 1 with GPUs, else 0; Ray then sets the job's CUDA_VISIBLE_DEVICES).
# Local (starts a private Ray on 127.0.0.1 with a 75 MiB object store):
#   python -m ladder -m hydra/launcher=ladder_ray step=00 scene=cornell_1al,cornell_3al
# Against a running cluster (`ray start --head` on the head node, `ray start --address=<head>:6379` on the
# workers; results_dir on a file system every node mounts at the same path):
#   python -m ladder -m hydra/launcher=ladder_ray hydra.launcher.ray.init.address=<head>:6379 \
#       results_dir=/shared/results ...
# With an address, object_store_memory and _node_ip_address are left to Ray (the cluster has its own).
# A launching host without GPUs for a GPU cluster: hydra.launcher.ray.remote.num_gpus=1.
# On Windows/macOS set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 (single-node only).
defaults:
  - ray

ray:
  init:
    address: null
    include_dashboard: false
    _node_ip_address: ${ladder_if_local_ray:${.address},127.0.0.1}
    object_store_memory: ${ladder_if_local_ray:${.address},78643200}
  remote:
    num_cpus: 1
    num_gpus: ${ladder_gpus_per_job:}
