# Primary config of `e2e-scale convert-frames`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: convert-frames           # the stage this config runs
