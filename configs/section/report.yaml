# @package _global_
# `e2e-scale report`: the study's report.md / report.html (every stage's tables and figures, the paper's
# order).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
report:
  html: true                   # also write report.html, self-contained: figures inlined as base64 [bool]
  sample_runs: 3               # runs whose own figures (trajectories, failures, rollout) are shown: smallest, middle, largest rung [runs]
  dpi: 110                     # resolution of the figures the report draws itself [dots per inch]
  protocol_why: {}             # config key -> why this profile departs from the paper there (the Protocol table's last column) [text]
