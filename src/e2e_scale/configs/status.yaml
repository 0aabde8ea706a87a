# Primary config of `e2e-scale status`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: status                 # the stage this config runs
