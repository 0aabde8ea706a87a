# Primary config of `e2e-scale held-out-frames`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: held-out-frames          # the stage this config runs
