# @package _global_
# Multirun jobs run as parallel local processes through submitit's local executor (a workstation):
# every job of the sweep starts at once, so size cpus_per_task/gpus_per_node to share the machine.
defaults:
  - override /hydra/launcher: submitit_local
hydra:
  launcher:
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # submitit's logs and pickles [path]
    timeout_min: 1440          # job time limit; the job gets a signal, then is killed [min]
    cpus_per_task: null        # CPU cores per task (recorded only; the local executor does not pin) [cores]
    gpus_per_node: 0           # GPUs per job, taken from CUDA_VISIBLE_DEVICES in order [GPUs]
    tasks_per_node: 1          # processes per job; > 1: DDP with one task per GPU (README) [processes]
    mem_gb: null               # memory per job (recorded only; not enforced locally) [GiB]
    nodes: 1                   # nodes per job: 1 on a workstation [nodes]
