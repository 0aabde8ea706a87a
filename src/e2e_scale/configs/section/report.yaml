# @package _global_
# `e2e-scale report`: the study's report.md / report.html (every stage's tables and figures, the paper's order).
report:
  html: true                   # also write report.html, self-contained: figures inlined as base64 [bool]
  sample_runs: 3               # runs whose own figures (trajectories, failures, rollout) are shown: smallest, middle, largest rung [runs]
  protocol_why: {}             # config key -> why this profile departs from the paper there (the Protocol table's last column) [text]
  dpi: 110                     # resolution of the figures the report draws itself [dots per inch]
