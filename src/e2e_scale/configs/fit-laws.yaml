# Primary config of `e2e-scale fit-laws`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: fit-laws                 # the stage this config runs
