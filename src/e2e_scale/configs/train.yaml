# Primary config of `e2e-scale train`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: train                 # the stage this config runs
