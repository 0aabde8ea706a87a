# Primary config of `e2e-scale train-evaluate`: one sweep job, train then evaluate one run of the study.
defaults:
  - common
  - _self_

stage: train-evaluate          # the stage this config runs
