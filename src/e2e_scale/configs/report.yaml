# Primary config of `e2e-scale report`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: report                   # the stage this config runs
