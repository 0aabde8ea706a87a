# @package _global_
# The laptop study: the whole pipeline on 2 CPU cores (world of ~18 h, a frame every 5 s, 128x48 images).
run_name: demo                 # artifact folder prefix
ladder:
  min_hours: 0.125             # smallest training split [h]: 7.5 min
  max_hours: 16.0              # largest training split [h]: 8 doublings, within the ~17 h train share
  segment_minutes: 1.0         # segment length [min]: sessions are 3-9 min here
