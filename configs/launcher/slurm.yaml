# @package _global_
# Multirun jobs go to SLURM through Hydra's submitit launcher: one job per rung x backbone x cameras x seed.
# Every key can be set on the command line, e.g. hydra.launcher.partition=gpu hydra.launcher.timeout_min=240.
defaults:
  - override /hydra/launcher: submitit_slurm
hydra:
  launcher:
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # submitit's logs and pickles [path]
    partition: null            # SLURM partition; null: the cluster's default [name]
    timeout_min: 1440          # job time limit (sbatch --time) [min]
    gpus_per_node: 1           # GPUs per job (sbatch --gpus-per-node) [GPUs]
    tasks_per_node: 1          # processes per job; set = gpus_per_node for DDP, one task per GPU (README) [processes]
    cpus_per_task: 16          # CPU cores per task (sbatch --cpus-per-task) [cores]
    mem_gb: 64                 # memory per job (sbatch --mem) [GiB]
    nodes: 1                   # nodes per job [nodes]
    max_num_timeout: 3         # requeues after a time-out or preemption; the job resumes from its checkpoint [count]
    signal_delay_s: 120        # the job is signalled this long before its time limit, to requeue itself [s]
    array_parallelism: 256     # jobs of the sweep running at once [jobs]
    account: null              # SLURM account to charge; null: your default [name]
    qos: null                  # quality of service; null: the default [name]
    constraint: null           # node features required, e.g. a100 [expression]
    additional_parameters: {}  # other sbatch options, e.g. {mail-type: END} [sbatch option: value]
    setup: null                # shell lines run before the job, e.g. ["module load cuda"] [commands]
