# @package _global_
# `e2e-scale closed-loop`: drive the trained model in a simulator loop and report MDBF (paper §6.3).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
closed_loop:
  scenarios: [motorway, rural]  # closed_loop/sim=world: motorway, rural (lane keeping on the rings), urban (grid, turns)
  region: 0                    # region of the synthetic world whose maps are driven [index]
  map_seed: 0                  # seed of the region's road network [-]
  ring_scale: null             # size of the ring roads (1: the generator's full size); null: the world's (world.ring_scale), so the curves are the training data's [factor]
  length_km: 4.0               # distance each instance drives [km]
  instances: 2                 # drives per scenario, spread over the ring and its lanes [count]
  speed_mps: null              # cruise speed the oracle and route use; null: the speed limit [m/s]
  daylight: day                # day | night | twilight: the renderer's light
  surface: dry                 # dry | wet | snow: the renderer's road surface
  rate_hz: 10.0                # control rate [Hz]
  reset_ahead_m: 20.0          # after a failure the ego restarts on the lane centre this far on [m]
  max_time_factor: 3.0         # an instance stops after this times the time its length takes [-]
  confidence: 0.95             # confidence level of the MDBF interval [fraction]
  batch: 16                    # instances per model call [count]
  rollout_steps: 40            # frames of the rollout figure [steps]
  vehicle:                     # kinematic bicycle model
    wheelbase_m: 2.8           # rear to front axle [m]
    length_m: 4.7              # footprint length [m]
    width_m: 1.9               # footprint width [m]
    rear_overhang_m: 0.95      # rear axle to rear bumper [m]
    max_steer_rad: 0.55        # steering angle limit [rad]
    max_steer_rate_radps: 0.8  # steering rate limit [rad/s]
    max_accel_mps2: 3.0        # acceleration limit [m/s^2]
    max_decel_mps2: 6.0        # braking limit [m/s^2]
    max_speed_mps: 45.0        # top speed [m/s]
  controller:                  # pure pursuit on the predicted path, PID on the speed it implies
    lookahead_s: 1.0           # look-ahead distance = this x speed [s]
    min_lookahead_m: 4.0       # shortest look-ahead distance [m]
    speed_horizon_s: 1.0       # target speed = the path's mean speed up to this time [s]
    kp: 1.0                    # proportional gain [1/s]
    ki: 0.1                    # integral gain [1/s^2]
    kd: 0.0                    # derivative gain [-]
    integral_limit: 5.0        # anti-windup bound of the integrated speed error [m]
  diagnosis:                   # why the policy leaves the road (diagnosis.json, diagnosis.png, the report)
    enabled: true              # measure lateral error against curvature, predicted curvature, controller sweep
    shadow_every: 3            # the model predicts on every n-th frame of the oracle's drive [steps]
    lookahead_s: [0.5, 1.0, 1.5, 2.0, 3.0]  # look-ahead times of the oracle's controller sweep [s]
    speed_factors: [0.8, 1.0, 1.2]  # cruise speeds of the sweep [x the scenario's]
    offsets_m: [-1.0, -0.5, 0.0, 0.5, 1.0]  # lateral offsets of the return-to-centre probe [m, left +]
    probe_poses: 20            # places per scenario the probe renders at each offset [count]
