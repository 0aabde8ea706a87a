# @package _global_
# Multirun jobs go to SLURM through Hydra's submitit launcher.
defaults:
  - override /hydra/launcher: submitit_slurm
hydra:
  launcher:
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # submitit's logs and pickles
    timeout_min: 1440          # job time limit [min]
    cpus_per_task: 16          # CPU cores per job [cores]
    gpus_per_node: 1           # GPUs per job [GPUs]
    tasks_per_node: 1          # processes per node [processes]
    mem_gb: 64                 # memory per job [GiB]
    nodes: 1                   # nodes per job [nodes]
    partition: null            # SLURM partition; null: the cluster's default
    max_num_timeout: 0         # requeues after a timeout; raise only once jobs resume from checkpoints
