# Primary config of `e2e-scale evaluate`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: evaluate                 # the stage this config runs
