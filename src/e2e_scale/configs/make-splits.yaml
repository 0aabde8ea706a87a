# Primary config of `e2e-scale make-splits`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: make-splits              # the stage this config runs
