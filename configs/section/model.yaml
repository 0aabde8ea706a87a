# @package _global_
# The trajectory model's prediction module (paper §4.2); the backbone and cameras are groups of their own.
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
model:
  token_dim: 512               # width of image/action/kinematic tokens and attention [features]
  heads: 8                     # attention heads of every cross-attention layer [count]
  planner_width: 1024          # hidden width of MLP_action, MLP_kin, MLP_traj; the paper tried 256-1024 [features]
  planner_layers: 2            # hidden layers of MLP_action and MLP_kin (MLP_traj has one more) [count]
  distance_bins_m: [0.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0, 150.0]  # lower edges of the action-distance one-hot bins [m]
  output_scale_m: 10.0         # the trajectory head's outputs are multiplied by this [m]
  prior: none                  # none: waypoints regressed directly (the paper) | constant_velocity: the head predicts offsets from straight-ahead-at-current-speed [-]
