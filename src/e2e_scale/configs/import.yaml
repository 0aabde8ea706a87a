# Primary config of `e2e-scale import`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: import                   # the stage this config runs
