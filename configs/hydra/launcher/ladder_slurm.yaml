# @package hydra.launcher
# Slurm via submitit (extra `cluster` = hydra-submitit-launcher).  Use: hydra/launcher=ladder_slurm
# One job array; each job (task) gets one GPU (gpus_per_node: 1 -> Slurm sets its CUDA_VISIBLE_DEVICES) and
# runs with XLA preallocation off.  results_dir (and so the sweep dir with its .submitit/ pickles and logs)
# must be on a file system every node mounts at the same path.  Set the site's partition/account (or gres,
# for clusters that want --gres=gpu:<type>:1 instead of --gpus-per-node) on the command line:
#   python -m ladder -m hydra/launcher=ladder_slurm hydra.launcher.partition=gpu \
#       hydra.launcher.account=myproj results_dir=/shared/results step=13 ...
#   ... hydra.launcher.gpus_per_node=null hydra.launcher.gres=gpu:a100:1          # gres instead
#   ... 'hydra.launcher.setup=[module load cuda/12,source /shared/restirjax/.venv/bin/activate,export XLA_PYTHON_CLIENT_PREALLOCATE=false]'
# array_parallelism caps how many of the array's jobs run at once (sbatch --array=0-N%P).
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
