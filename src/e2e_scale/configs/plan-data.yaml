# Primary config of `e2e-scale plan-data`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: plan-data                # the stage this config runs
