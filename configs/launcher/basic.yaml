# @package _global_
# Multirun jobs run one after another in this process (Hydra's basic launcher): the default.
defaults:
  - override /hydra/launcher: basic
