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
