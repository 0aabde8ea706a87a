# Composed by every stage (its primary config is `defaults: [common, _self_]` and `stage: <name>`, made by
# stages/registry.py): the schema, the sections, the switchable groups.
defaults:
  - schema                  # structured schema (src/e2e_scale/config.py): unknown keys fail at start-up
  - section/paths
  - section/world
  - section/camera
  - section/generate
  - section/importer
  - format: native          # how source= is read: an import format plug-in (e2e-scale --help lists them; src/e2e_scale/importers/)
  - frames: files           # files | shards: how camera frames are stored (configs/frames/, docs/data-format.md)
  - section/convert_frames
  - section/validate
  - section/split
  - section/ladder
  - section/label
  - section/fit_laws
  - section/plan_data
  - section/model
  - section/train
  - section/held_out_frames
  - section/evaluate
  - section/plan
  - section/closed_loop
  - closed_loop/sim: world  # the closed-loop simulator plug-in (e2e-scale --help lists them; src/e2e_scale/sim/backends.py)
  - section/report
  - section/pipeline
  - _self_                  # the keys below, before the profile so the profile can change them
  - profile: demo           # demo | test | paper: sizes of the study
  - launcher: basic         # basic (in turn, here) | local (submitit processes) | slurm: where `-m` sweeps run
  - dataset: null           # training rung of the ladder, e.g. dataset=512h (names: configs/dataset/)
  - backbone: rn18          # rn18 | rn50: the perception backbone (configs/backbone/)
  - cameras: front          # front | three: cameras fed to the model (configs/cameras/)

# >>> the schema's top-level keys, written by `python -m e2e_scale.configs_gen` from e2e_scale.config.Config
stage: status                  # the stage this config runs (each stage's primary config sets it)
run_name: demo                 # name of the run, the prefix of artifact folders (set by the profile)
source: null                   # your data: a log folder (format=native) or a dataset folder to import (format=...); null: this config's generate artifact
seeds: null                    # training seeds of the study, e.g. [0,1,2]: each rung trained once per seed; null: train.seed
study_run: null                # train-evaluate: run i of the study's grid (registry.study_grid; make sweep); null: this config's run [index]
shards: null                   # generate/validate/label as N parts, one per job (-m shard='range(N)'); then once without shard= to merge [parts]
shard: null                    # the part this job builds, 0..shards-1; null with shards set: merge the finished parts [index]
force: false                   # true: rebuild this stage's artifact even when it is finished
log_level: INFO                # DEBUG | INFO | WARNING
# <<< the schema's top-level keys

hydra:
  job:
    name: ${stage}          # Hydra job name = the stage
    chdir: false            # stages run in the directory they were started from
  run:
    dir: ${paths.root}/.hydra/${stage}/${now:%Y-%m-%d_%H-%M-%S}   # Hydra's own logs, not artifacts
  sweep:
    dir: ${paths.root}/.hydra/${stage}-multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job_logging:
    formatters:
      simple:
        format: "%(asctime)s %(levelname)s %(name)s: %(message)s"
    root:
      level: ${log_level}
