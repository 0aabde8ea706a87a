# @package _global_
# `e2e-scale plan-data`: hours to drive for per-action FDE targets, at the natural mix and curated by cluster
# (docs/plan-data.md).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
plan_data:
  targets:                     # action type -> change of its FDE to reach, relative to the law's value at current_hours: -0.05 or "-5%"; null: not planned [fraction]
    lane_keeping: null         # lane keeping (fit-laws' lane_keeping) [fraction]
    lane_change: -0.05         # both lane changes together [fraction]
    lane_change_left: null     # left lane changes, where fit-laws fitted them apart [fraction]
    lane_change_right: null    # right lane changes, where fit-laws fitted them apart [fraction]
    turning: -0.05             # turns [fraction]
  group: null                  # fit-laws group whose laws are planned, e.g. rn18-1cam; null: the first of Table 2 [name]
  current_hours: null          # hours held now, where the targets start from; null: the largest rung fitted (a laws_csv: its current_hours column) [h]
  capacity: null               # most hours collectable like one cluster, as a multiple of its hours in the train pool; null: unbounded ("collect more like cluster X") [x]
  on_unreachable: error        # error: a target below a law's floor (or without a law) stops with one line | note: the plan lists it and plans the others
  laws_csv: null               # a laws table instead of the study's fit-laws (group,scenario,estimator,normaliser,<parameters>[,replicate,current_hours]; e.g. a plan-data laws.csv) [path]
  clusters_csv: null           # cluster compositions instead of the study's split and labels (cluster,hours,<action type hours>...); null with laws_csv: natural mix only [path]
  figure: true                 # write figures/plan.png [bool]
  check:                       # the held-out test of the plan's assumption (pipeline.plan_check)
    scenario: turning          # action type the curated rung is rich in [name]
    rung: null                 # natural rung the curated one matches in hours, e.g. 4h; null: the ladder's second-largest [name]
    seeds: null                # training seeds of both rungs' runs; null: the study's (fit_laws.seeds, else train.seed) [ints]
