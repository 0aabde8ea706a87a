# @package _global_
# A tiny world for the test suite: seconds to generate.
run_name: test                 # artifact folder prefix
world:
  hours: 0.5                   # total driving time [h]
  regions: 3                   # regions [count]
  hub_grid_nodes: 4            # a small central grid [count]
  ring_scale: 0.4              # smaller ring roads: smaller maps [factor]
  hub_regions: 1               # heavily driven regions [count]
  session_min_minutes: 1.0     # shortest session [min]
  session_max_minutes: 3.0     # longest session [min]
camera:
  width: 64                    # image width [px]
  height: 24                   # image height [px]
  stride: 100                  # a frame every 10 s [states]
generate:
  workers: 1                   # worker processes [processes]
  contact_sheet_frames: 4      # contact-sheet frames [frames]
  contact_sheet_width: 160     # contact-sheet frame width [px]
split:
  restarts: 5                  # allocation passes [count]
  workers: 1                   # conversion processes [processes]
  ratios:                      # share of hours per split [fraction]: 2 % of 0.5 h is smaller than any cluster
    train: 0.8
    val: 0.1
    test: 0.1
held_out_frames:
  stride:                      # held-out sessions rendered every 2 s (training: every 10 s) [states]
    val: 20                    # [states]
    test: 20                   # [states]
  workers: 1                   # rendering processes [processes]
ladder:
  min_hours: 0.0625            # smallest training split [h]: 3.75 min
  max_hours: 0.25              # largest training split [h]: 3 rungs within the ~0.4 h train share
  segment_minutes: 0.5         # segment length [min]: sessions are 1-3 min here
