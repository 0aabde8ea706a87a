# Primary config of `e2e-scale generate`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: generate                 # the stage this config runs
