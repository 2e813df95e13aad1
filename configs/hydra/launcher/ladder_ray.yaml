# @package hydra.launcher
# Ray launcher (extra `ray`: hydra-ray-launcher is NOT installed by default).  Pins that work:
#   ray==2.60.0, cloudpickle<3, joblib<1.6 (hydra-ray-launcher 1.2 pickles with the old API).
# Local (starts a private Ray on 127.0.0.1):
#   python -m ladder -m hydra/launcher=ladder_ray step=00 scene=cornell_1al,cornell_3al
# Against an existing cluster (its object store is already sized, so do not pass one):
#   python -m ladder -m hydra/launcher=ladder_ray hydra.launcher.ray.init.address=auto \
#       +hydra.launcher.ray.init.object_store_memory=null ...
# On Windows/macOS set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 (single-node only).
defaults:
  - ray

ray:
  init:
    address: null
    include_dashboard: false
    _node_ip_address: 127.0.0.1
  remote:
    num_cpus: 1
    num_gpus: 0
