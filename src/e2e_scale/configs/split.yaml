# Primary config of `e2e-scale split`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: split                    # the stage this config runs
