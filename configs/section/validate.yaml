# @package _global_
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
validate:
  max_speed_mps: 90.0          # fastest plausible vehicle speed; faster consecutive fixes are jumps [m/s]
  max_jump_slack_m: 5.0        # position noise allowed on top of max speed between two fixes [m]
  decode_frames: true          # decode every JPEG (false: only check that each file exists)
  workers: 2                   # processes checking maps and sessions in parallel (does not change the output) [processes]
  nominal_rate_hz: 10.0        # the format's ego-state rate; a session measured off it is quarantined [Hz]
  rate_tolerance: 0.05         # allowed relative deviation of a session's measured rate (1 / median step) [fraction]
  max_position_error_m: 5.0    # lat/lon on the frame's tangent plane against x/y, at the frame origin [m]
  position_error_share: 0.05   # more allowed per metre from the origin (a UTM map frame's grid turn and scale) [m/m]
  max_successor_gap_m: 2.0     # a lane's end to the start of each successor [m]
  max_neighbour_angle_deg: 90.0  # direction difference of a lane and its left/right neighbour (oncoming: ~180) [deg]
