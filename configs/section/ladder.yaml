# @package _global_
# `e2e-scale make-splits`: the cumulative training ladder drawn from the train split (paper §3.1).
ladder:
  min_hours: 16.0              # smallest training split [h]
  max_hours: 8192.0            # largest training split [h]; max/min must be a power of two
  granularity: segment         # segment: contiguous pieces of sessions | session: whole sessions
  segment_minutes: 5.0         # segment length when granularity=segment (last piece of a session shorter) [min]
  candidates: 64               # units compared for ODD fit at each selection step [count]
  seed: 0                      # random seed of the selection order
  tolerance: 0.01              # largest allowed relative gap between a rung's hours and its size [fraction]
