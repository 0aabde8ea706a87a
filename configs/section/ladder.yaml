# @package _global_
# `e2e-scale make-splits`: the cumulative training ladder drawn from the train split (paper §3.1).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
ladder:
  min_hours: 16.0              # smallest training split [h]
  max_hours: 8192.0            # largest training split; max/min must be a power of two [h]
  granularity: cluster         # cluster: whole session clusters, the paper's growth (split.pool_share, odd_weight, oversize) | segment: contiguous pieces of sessions | session: whole sessions
  segment_minutes: 5.0         # segment length when granularity=segment (last piece of a session shorter) [min]
  candidates: 64               # segment/session: units compared for ODD fit at each selection step [count]
  restarts: 20                 # cluster: randomised growth passes; the best sum of rung fits wins [count]
  seed: 0                      # random seed of the selection order / growth passes
  tolerance: 0.01              # relative gap between a rung's hours and its size: segment/session fail beyond it; cluster holds it where clusters allow and states the achieved size otherwise [fraction]
  curated: []                  # extra rungs of whole train clusters richest in an action, each [{scenario: turning, rung: 4h}]: publishes rung 4h-turning of the 4h rung's hours (plan-data's held-out test; dataset.name=4h-turning adds its own) [list]
