# Primary config of `e2e-scale plan`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: plan                 # the stage this config runs
