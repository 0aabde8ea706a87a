# Primary config of `e2e-scale label`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: label                    # the stage this config runs
