# Primary config of `e2e-scale closed-loop`: the shared sections plus the stage's name.
defaults:
  - common
  - _self_

stage: closed-loop              # the stage this config runs
