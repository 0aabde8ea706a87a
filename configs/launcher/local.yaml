# @package _global_
# Multirun jobs run one after another in this process (Hydra's basic launcher).
defaults:
  - override /hydra/launcher: basic
