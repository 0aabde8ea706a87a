# Primary config of `e2e-scale frame-cache`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: frame-cache                 # the stage this config runs
