# @package _global_
validate:
  max_speed_mps: 90.0          # fastest plausible vehicle speed; faster consecutive fixes are jumps [m/s]
  max_jump_slack_m: 5.0        # position noise allowed on top of max speed between two fixes [m]
  decode_frames: true          # decode every JPEG (false: only check that each file exists)
  workers: 2                   # processes checking maps and sessions in parallel (does not change the output) [processes]
