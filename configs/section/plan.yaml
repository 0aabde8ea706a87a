# @package _global_
# `e2e-scale plan`: sample-steps and GPU-hours of a ladder under three schedules (paper Figure 3).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
plan:
  min_hours: 16.0              # smallest rung (the paper's); null: ladder.min_hours [h]
  max_hours: 8192.0            # largest rung (the paper's); null: ladder.max_hours [h]
  samples_per_s: 850.0         # measured training throughput per GPU; ~850 is the paper's A100 [samples/s]
  gpus: 8                      # GPUs per run, for wall-clock hours [count]
  frames_per_hour: 36000.0     # training samples per hour of driving; 10 Hz = 36,000 [samples/h]
  base_epochs: 2.0             # m of the linearly decreasing schedule
  constant_epochs: null        # epochs of the constant-epochs schedule; null: the smallest rung's linear epochs
  constant_compute_samples: null  # sample-steps of the constant-compute schedule; null: the largest rung's
  scale_table: null            # JSON of benchmarks/scale.py --out to project the data stages from; null: the shipped 10/100/1,000 h measurement (logs/scale_measured.json) [path]
  project_hours: 8192.0        # world size the data stages' cost is projected to [h]
  node_cores: 64               # cores of the node the projection runs the per-session stages on [cores]
