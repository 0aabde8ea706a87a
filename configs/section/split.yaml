# @package _global_
# `e2e-scale split`: geofenced, ODD-balanced train/val/test split on H3 cells (paper §3.1-3.2, appendix).
# Generated from the schema's field metadata by `python -m e2e_scale.configs_gen`: edit the fields, not this.
split:
  resolution: 11               # H3 resolution of the geofence cells; 11: 24.91 m edge, the paper's [level]
  max_gap_m: 5.0               # consecutive fixes further apart get points interpolated this densely [m]
  buffer_rings: 0              # also keep splits this many cell rings apart (0: no shared cell only) [rings]
  ratios:                      # share of driving hours per split; must sum to 1 [fraction]
    train: 0.96
    val: 0.02
    test: 0.02
  odd_targets:                 # target ODD mix of every split, the paper's [fraction of driving time]
    road_type:
      motorway: 0.36
      urban: 0.52
      residential: 0.08
      rural: 0.04
    daylight:                  # solar elevation class
      day: 0.84
      night: 0.09
      twilight: 0.07
    surface:                   # road surface; snow means snow or ice
      dry: 0.7
      wet: 0.25
      snow: 0.05
    # speed: 10 km/h bins of the ego speed ("0-10" ... "120-130", "130+") [fraction]. The paper balances speed
    # too (§3.2) but prints no target, so when this key is left out the target is the pool's own speed mix
    # (all usable sessions for the split, the train pool for the ladder); give shares per bin here to impose
    # one.
  odd_weight: 1.0              # weight of the mean ODD TV distance against the relative hour error [factor]
  pool_share: 0.5              # each step draws a cluster from this smallest share of the remaining [fraction]
  oversize: 0.5                # a cluster above (1 + this) x a split's target hours never goes there [fraction]
  restarts: 100                # randomised allocation passes; the best objective wins (~450/s) [count]
  seed: 0                      # random seed of the allocation passes
  workers: 2                   # processes converting lat/lon to cells (does not change the output) [processes]
  map_stride: 20               # plot every n-th fix on the map figure [states]
  share_tolerance: 0.5         # a split short of its target share by more than this of it stops the split (unless allow_degenerate) [fraction]
  allow_degenerate: false      # publish a split whose largest cluster outgrows the train share or whose splits miss their targets, with a WARNING [bool]
  cut_giant: false             # a cluster above the train share (one city's fleet): drop the states inside its busiest cells until it fits; they join no split, the hours lost are stated (docs/importers.md) [bool]
  cut_max_loss: 0.25           # split.cut_giant gives up where the dropped cells would hold more than this share of all hours [fraction]
