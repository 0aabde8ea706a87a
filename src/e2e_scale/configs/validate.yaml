# Primary config of `e2e-scale validate`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: validate                 # the stage this config runs
