# Primary config of `e2e-scale pipeline`: the whole study, generate -> ... -> report, through the artifact store.
defaults:
  - common
  - _self_

stage: pipeline                 # the stage this config runs
