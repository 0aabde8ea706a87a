# @package _global_
# `e2e-scale pipeline`: which optional steps the whole study runs (the grid is fit_laws.backbones x
# camera_sets x seeds).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
pipeline:
  plan: true                   # write the schedule plan (paper Figure 3) [bool]
  closed_loop: true            # drive every trained run in the closed loop for MDBF [bool]
  plan_data: false             # write the data-collection plan after fit-laws (plan_data.targets; docs/plan-data.md) [bool]
  plan_check: false            # test plan-data's assumption: train and evaluate the curated rung plan_data.check with the study's seeds before plan-data (off where pipeline.budget_s cannot hold it) [bool]
  report: true                 # write <root>/report/report.md and report.html at the end [bool]
  budget_s: null               # size the study to this wall time from a few-second probe of the machine (training/budget.py: fewer closed-loop km, then fewer steps, then a smaller world); null: as configured [s]
  budget_seeds: 1              # seeds a rung trains where budget_s allows them (seeds first to go where it does not); the study's own seeds when it sets more [count]
